//! `Material`: isotropic elasticity with Rayleigh damping.

use crate::errors::Error;
use octoflex_core as core;
use pyo3::prelude::*;

/// Isotropic linear-elastic material (SI units).
#[pyclass(module = "octoflex._core", frozen)]
#[derive(Clone)]
pub struct Material {
    pub inner: core::Material,
}

#[pymethods]
impl Material {
    #[new]
    #[pyo3(signature = (young=1e5, poisson=0.3, density=1000.0, rayleigh_stiffness=0.0, rayleigh_mass=0.0))]
    fn new(young: f64, poisson: f64, density: f64, rayleigh_stiffness: f64, rayleigh_mass: f64) -> PyResult<Self> {
        let inner = core::Material { young, poisson, density, rayleigh_stiffness, rayleigh_mass };
        inner.validate().map_err(Error::from)?;
        Ok(Self { inner })
    }
    #[getter]
    fn young(&self) -> f64 {
        self.inner.young
    }
    #[getter]
    fn poisson(&self) -> f64 {
        self.inner.poisson
    }
    #[getter]
    fn density(&self) -> f64 {
        self.inner.density
    }
    #[getter]
    fn rayleigh_stiffness(&self) -> f64 {
        self.inner.rayleigh_stiffness
    }
    #[getter]
    fn rayleigh_mass(&self) -> f64 {
        self.inner.rayleigh_mass
    }
    fn __repr__(&self) -> String {
        let m = &self.inner;
        format!("Material(young={}, poisson={}, density={}, rayleigh_stiffness={}, rayleigh_mass={})", m.young, m.poisson, m.density, m.rayleigh_stiffness, m.rayleigh_mass)
    }
}
