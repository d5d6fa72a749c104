//! Isotropic linear-elastic material with Rayleigh damping.

use thiserror::Error;

/// Errors of material parameters; each message says how to fix the input.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum MaterialError {
    #[error("young's modulus must be a finite number > 0 (Pa), got {0}; soft tissue is typically 1e3..1e5 Pa")]
    Young(f64),
    #[error("poisson ratio must satisfy -1 < nu < 0.5, got {0}; use e.g. 0.45 for nearly incompressible tissue (0.5 locks)")]
    Poisson(f64),
    #[error("density must be a finite number > 0 (kg/m^3), got {0}; water is 1000")]
    Density(f64),
    #[error("rayleigh damping coefficients must be finite and >= 0, got stiffness={0}, mass={1}; use 0 for no damping (e.g. stiffness 0.005 s, mass 2 1/s for soft tissue)")]
    Damping(f64, f64),
}

/// Isotropic linear elasticity (SI units).
///
/// Rayleigh damping `D = rayleigh_stiffness * K + rayleigh_mass * M` (the paper's
/// `D = alpha K + beta M`; SOFA's `rayleighStiffness` / `rayleighMass`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Material {
    /// Young's modulus `E` in Pa. Must be > 0.
    pub young: f64,
    /// Poisson ratio `nu`, `-1 < nu < 0.5`.
    pub poisson: f64,
    /// Mass density `rho` in kg/m^3. Must be > 0.
    pub density: f64,
    /// Rayleigh stiffness coefficient `alpha` in s. Default 0.
    pub rayleigh_stiffness: f64,
    /// Rayleigh mass coefficient `beta` in 1/s. Default 0.
    pub rayleigh_mass: f64,
}

impl Default for Material {
    /// `E = 1e5 Pa`, `nu = 0.3`, `rho = 1000 kg/m^3`, no damping (the paper's beam).
    fn default() -> Self {
        Self { young: 1e5, poisson: 0.3, density: 1000.0, rayleigh_stiffness: 0.0, rayleigh_mass: 0.0 }
    }
}

impl Material {
    /// Checks every parameter; returns the first problem found.
    pub fn validate(&self) -> Result<(), MaterialError> {
        if !(self.young.is_finite() && self.young > 0.0) {
            return Err(MaterialError::Young(self.young));
        }
        if !(self.poisson.is_finite() && self.poisson > -1.0 && self.poisson < 0.5) {
            return Err(MaterialError::Poisson(self.poisson));
        }
        if !(self.density.is_finite() && self.density > 0.0) {
            return Err(MaterialError::Density(self.density));
        }
        let (a, b) = (self.rayleigh_stiffness, self.rayleigh_mass);
        if !(a.is_finite() && b.is_finite() && a >= 0.0 && b >= 0.0) {
            return Err(MaterialError::Damping(a, b));
        }
        Ok(())
    }

    /// Lamé parameters `(lambda, mu)`:
    /// `lambda = E nu / ((1 + nu)(1 - 2 nu))`, `mu = E / (2 (1 + nu))`.
    pub fn lame(&self) -> (f64, f64) {
        let (e, nu) = (self.young, self.poisson);
        (e * nu / ((1.0 + nu) * (1.0 - 2.0 * nu)), e / (2.0 * (1.0 + nu)))
    }
}

/// Constitutive law of the elastic forces (the material parameters are shared: the
/// nonlinear laws linearise to the linear one at rest).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Law {
    /// Cauchy strain, small displacements: `f = K u` (the paper's implementation).
    #[default]
    Linear,
    /// Corotational hexahedra: per-cell rotation `R` (polar decomposition at the cell
    /// centre), `f = R K (Rᵀ x − X)`, tangent `R K Rᵀ`.
    Corotational,
    /// Stable Neo-Hookean (Smith et al. 2018), projected Newton tangent.
    NeoHookean,
}

impl Law {
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "linear" => Some(Self::Linear),
            "corotational" => Some(Self::Corotational),
            "neo_hookean" | "neohookean" | "neo-hookean" => Some(Self::NeoHookean),
            _ => None,
        }
    }

    pub fn name(&self) -> &'static str {
        match self {
            Self::Linear => "linear",
            Self::Corotational => "corotational",
            Self::NeoHookean => "neo_hookean",
        }
    }

    pub const NAMES: &'static [&'static str] = &["linear", "corotational", "neo_hookean"];
}
