//! Large deformations in the simulation: the global side of the corotational and
//! Neo-Hookean laws (element math in [`crate::fem::corotational`] and
//! [`crate::fem::neo_hookean`]).
//!
//! A *linearisation* at a displacement `u` holds what every solve needs:
//!
//! * the internal force `f_int(u) = Σ_c f_c(u_c)` and elastic energy `E(u)`;
//! * the tangent `K_T(u)`: corotational `Σ_c R_c (fill_c h K1) R_cᵀ` kept as the per-cell
//!   rotations and applied matrix-free ([`MatrixFreeOperator::apply_rotated`], the cost
//!   of the linear kernel plus two 3×3 products per cell node), Neo-Hookean the assembled
//!   projected element tangents in the pattern of `K`; assembled for the corotational law
//!   too when a preconditioner needs the matrix (Jacobi, a rebuilt multilevel hierarchy);
//! * the number of inverted cells (`det F ≤ 0` at the centre / at a Gauss point).
//!
//! Every operator of [`Simulation`] (`apply_system`, `system_matrix`, the preconditioners)
//! then uses `K_T` in place of `K`:
//!
//! * **implicit Euler** (one linearisation per step, at the start-of-step `u`):
//!   `(M(1+hβ) + (hα+h²) K_T + h² K_s) Δv = h (f − f_int(u) − K_s u − (α K_T + β M) v)`;
//! * **static equilibrium**: Newton, `K_T(x_k) Δx = f − f_int(x_k) − K_s x_k`, with a
//!   backtracking line search (Armijo on the total potential energy for Neo-Hookean, on
//!   the residual norm for corotational, whose tangent holds `R` fixed and is therefore
//!   not the exact derivative: its iterations converge linearly, Neo-Hookean's
//!   quadratically near the solution).
//!
//! Multilevel preconditioners with a tangent that changes every linearisation
//! ([`TangentPreconditioner`]): the default `Corotated` keeps the hierarchy of the *linear*
//! system (built once, keyed as for the linear law) and follows the rotations (corotated
//! coarse operators, or a conjugation by per-node rotations); `Rebuild` assembles `K_T`
//! and rebuilds the Galerkin hierarchy from it each time.


mod evaluate;
mod newton;
#[cfg(test)]
mod tests;

pub(crate) use evaluate::RotatedPreconditioner;

use super::error::SimulationError;
use super::preconditioners::Basis;
use super::simulation::Simulation;
pub use crate::fem::Law;

/// How a multilevel preconditioner (BPX, multigrid) follows a tangent that changes every
/// linearisation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TangentPreconditioner {
    /// The default: the preconditioner follows the rotations without a rebuild.
    ///
    /// * Multigrid, corotational law, time steps: the linear hierarchy's coarse operators
    ///   re-rotated at every linearisation, cell by cell (`A_l = B_l + c_k Σ_C R_C K_C R_Cᵀ`,
    ///   `K_C` the condensed linear stiffness of coarse cell `C`, `R_C` the polar factor of
    ///   the fill-weighted sum of the fine rotations under it; see
    ///   [`crate::solver::multigrid::CorotatedLevels`]), the finest level smoothing the
    ///   current tangent with its rotated block diagonal, plus one local smoothing step on
    ///   the nodes of cells strained beyond [`MultigridParams::local_smoothing_strain`]
    ///   (strongly strained cells near a load rotate unlike their neighbours, which only the
    ///   fine smoother sees; with an infinite threshold, one Chebyshev degree more on the
    ///   whole finest level instead). The first coarse level's correction is two V-cycles by
    ///   default (`MultigridParams::first_coarse_cycles`). The coarse space stays the
    ///   trilinear one (it holds the translations exactly), only its operators follow the
    ///   rotations, and no state is kept beyond the current rotations (a restored run
    ///   continues bit for bit).
    /// * BPX with the corotational law, and the Newton iterations of a corotational static
    ///   solve: the linear hierarchy conjugated by per-node rotations `R̄` (the polar factor
    ///   of the sum of the adjacent cells' rotations; identity on nodes with a fixed axis),
    ///   `z = R̄ P_lin(R̄ᵀ r)`: where a region has rotated rigidly by `Q`, its tangent is
    ///   `Q K Qᵀ` and `Q P_lin Qᵀ` preconditions it as `P_lin` does `K`. Symmetric positive
    ///   definite whatever the tangent (Newton's exact tangent may be indefinite cell by cell).
    /// * Neo-Hookean: the linear hierarchy; a time step's V-cycle applies the current
    ///   tangent on its finest level, a Newton iteration the linear one.
    Corotated,
    /// The reference: the Galerkin hierarchy rebuilt from the assembled current tangent at
    /// every linearisation (the exact coarse operators, at the cost of an assembly, the
    /// Galerkin products and a coarse factorisation per linearisation).
    Rebuild,
}

impl TangentPreconditioner {
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "corotated" => Some(Self::Corotated),
            "rebuild" => Some(Self::Rebuild),
            _ => None,
        }
    }
    pub fn name(&self) -> &'static str {
        match self {
            Self::Corotated => "corotated",
            Self::Rebuild => "rebuild",
        }
    }
    pub const NAMES: &'static [&'static str] = &["corotated", "rebuild"];
}

/// Newton settings of the nonlinear static solve.
#[derive(Debug, Clone, Copy)]
pub struct NewtonParams {
    /// Relative residual target `‖Π r‖ ≤ tol · max(‖Π f‖, ‖Π r₀‖)`. Default 1e-6.
    pub tolerance: f64,
    /// Newton iterations at most. Default 100.
    pub max_iterations: usize,
    /// Backtracking line search. Default true.
    pub line_search: bool,
}

impl Default for NewtonParams {
    fn default() -> Self {
        Self { tolerance: 1e-6, max_iterations: 100, line_search: true }
    }
}

/// The state of one linearisation (see the module docs).
pub(crate) struct Linearization {
    /// Per-cell rotations (corotational only; empty otherwise).
    pub rotations: Vec<[f64; 9]>,
    /// Assembled tangent in the pattern of `K` (when needed).
    pub tangent: Option<Vec<[f64; 9]>>,
    /// Internal elastic force `f_int(u)`.
    pub force: Vec<f64>,
    /// Elastic energy (NaN where not evaluated: see `Simulation::linearize_for_step`).
    pub energy: f64,
    pub inverted: usize,
    /// Bumped at every linearisation (keys rebuilt preconditioners).
    pub version: u64,
    /// Corotational with the consistent tangent: `tangent` (assembled) is the operator,
    /// not the rotations.
    pub matrix_tangent: bool,
    /// Per-node rotations (corotational, where the linear hierarchy is conjugated by them:
    /// BPX and Newton iterations, see [`TangentPreconditioner::Corotated`]; else empty).
    pub node_rotations: Vec<[f64; 9]>,
    /// Per-cell strain `‖Rᵀ F − I‖_F` at the cell centre (corotational, where the cell
    /// rotations were computed in lanes; else empty): selects the finest level's locally
    /// smoothed nodes (see [`MultigridParams::local_smoothing_strain`]).
    pub strain: Vec<f64>,
}

/// Gathers the 24 nodal values of a cell.

impl Simulation {
    /// The constitutive law of the elastic forces.
    pub fn law(&self) -> Law {
        self.law
    }

    /// Selects the law. The state is kept; the next step or solve linearises at it.
    pub fn set_law(&mut self, law: Law) {
        let refill = self.adaptive.is_some() && (law == Law::NeoHookean) != (self.law == Law::NeoHookean);
        self.law = law;
        if refill {
            // (The leaves' matrices depend on whether the law is Neo-Hookean.)
            self.rebuild_operators();
        }
        self.lin = None;
        self.system_version += 1;
        self.multilevel = None;
    }

    /// How multilevel preconditioners follow the changing tangent of a nonlinear law.
    pub fn tangent_preconditioner(&self) -> TangentPreconditioner {
        self.tangent_preconditioner
    }

    pub fn set_tangent_preconditioner(&mut self, mode: TangentPreconditioner) {
        self.tangent_preconditioner = mode;
        self.multilevel = None;
    }

    /// Newton settings of the nonlinear static solve.
    pub fn newton_params(&self) -> NewtonParams {
        self.newton
    }

    pub fn set_newton_params(&mut self, p: NewtonParams) -> Result<(), SimulationError> {
        if !(p.tolerance.is_finite() && p.tolerance > 0.0) || p.max_iterations == 0 {
            return Err(SimulationError::NewtonParams { tolerance: p.tolerance, max_iterations: p.max_iterations });
        }
        self.newton = p;
        Ok(())
    }

    pub(super) fn nonlinear(&self) -> bool {
        self.law != Law::Linear
    }

    /// Whether the current basis needs the assembled tangent.
    pub(super) fn needs_assembled_tangent(&self) -> bool {
        self.law == Law::NeoHookean
            || match self.solver.basis {
                Basis::Jacobi => true,
                Basis::Bpx | Basis::Multigrid => self.tangent_preconditioner == TangentPreconditioner::Rebuild,
                _ => false,
            }
    }

    /// Whether the tangent preconditioner conjugates the linear hierarchy by per-node
    /// rotations (the default with BPX, and in Newton iterations).
    pub(super) fn rotates_nodes(&self) -> bool {
        self.tangent_preconditioner == TangentPreconditioner::Corotated && (self.solver.basis == Basis::Bpx || self.in_newton)
    }

    /// Whether the multigrid re-rotates its coarse levels at every linearisation (the
    /// default for corotational time steps).
    pub(super) fn corotates_levels(&self) -> bool {
        self.law == Law::Corotational && self.solver.basis == Basis::Multigrid && self.tangent_preconditioner == TangentPreconditioner::Corotated && !self.in_newton && self.disc.is_uniform()
    }

    /// Whether the V-cycle's finest level applies the linear operator the hierarchy was
    /// built from instead of the current tangent: in Newton iterations, whose exact tangent
    /// may be indefinite cell by cell (a smoother on it would not be SPD).
    pub(super) fn linear_fine_level(&self) -> bool {
        self.nonlinear() && self.tangent_preconditioner == TangentPreconditioner::Corotated && self.in_newton
    }

    /// Per-node rotations of the conjugated linear hierarchy, when in use.
    pub(super) fn rotated_nodes(&self) -> Option<&[[f64; 9]]> {
        match self.current_lin() {
            Some(l) if self.rotates_nodes() && !l.node_rotations.is_empty() => Some(&l.node_rotations),
            _ => None,
        }
    }

    /// The current linearisation when the law is nonlinear and one exists.
    pub(super) fn current_lin(&self) -> Option<&Linearization> {
        if self.nonlinear() { self.lin.as_ref() } else { None }
    }
}
