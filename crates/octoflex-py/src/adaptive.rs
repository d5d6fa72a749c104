//! `AdaptiveParams`: the parameters of adaptive mechanical leaves, passed to
//! `Simulation(..., adaptive=AdaptiveParams(...))`. Converts only.

use crate::errors::Error;
use octoflex_core as core;
use pyo3::prelude::*;

/// Adaptive mechanical leaves (N_FE): leaves between `min_level` and `max_level` refine
/// where the strain (and its rate) varies and merge where it does not, with hysteresis.
/// `None` values take the body's defaults (`min_level`: Nmax − 2, `max_level`: Nmax,
/// `coarsen_tolerance`: 2 % of the finest cell size, `fixed_level`: `max_level − 1`).
#[pyclass(module = "octoflex._core", frozen)]
#[derive(Clone)]
pub struct AdaptiveParams {
    #[pyo3(get)]
    pub min_level: Option<u32>,
    #[pyo3(get)]
    pub max_level: Option<u32>,
    #[pyo3(get)]
    pub refine_strain: f64,
    #[pyo3(get)]
    pub coarsen_strain: f64,
    #[pyo3(get)]
    pub rate_time: f64,
    #[pyo3(get)]
    pub coarsen_tolerance: Option<f64>,
    #[pyo3(get)]
    pub max_changes: usize,
    #[pyo3(get)]
    pub min_change_fraction: f64,
    #[pyo3(get)]
    pub interval: usize,
    coarse: core::CoarseMaterial,
    #[pyo3(get)]
    pub fixed_level: Option<u32>,
}

#[pymethods]
impl AdaptiveParams {
    #[new]
    #[pyo3(signature = (min_level=None, max_level=None, refine_strain=0.15, coarsen_strain=0.04, rate_time=0.05, coarsen_tolerance=None, max_changes=2000, min_change_fraction=0.02, interval=5, coarse_material="condensation", fixed_level=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        min_level: Option<u32>,
        max_level: Option<u32>,
        refine_strain: f64,
        coarsen_strain: f64,
        rate_time: f64,
        coarsen_tolerance: Option<f64>,
        max_changes: usize,
        min_change_fraction: f64,
        interval: usize,
        coarse_material: &str,
        fixed_level: Option<u32>,
    ) -> PyResult<Self> {
        let coarse = core::CoarseMaterial::parse(coarse_material)
            .ok_or_else(|| Error::Input(format!("coarse_material must be one of {:?}, got {coarse_material:?}", core::CoarseMaterial::NAMES)))?;
        Ok(Self { min_level, max_level, refine_strain, coarsen_strain, rate_time, coarsen_tolerance, max_changes, min_change_fraction, interval, coarse, fixed_level })
    }

    /// `"condensation"` (the default) or `"fill"`.
    #[getter]
    fn coarse_material(&self) -> &'static str {
        self.coarse.name()
    }

    fn __repr__(&self) -> String {
        format!(
            "AdaptiveParams(min_level={:?}, max_level={:?}, refine_strain={}, coarsen_strain={}, interval={}, coarse_material={:?})",
            self.min_level, self.max_level, self.refine_strain, self.coarsen_strain, self.interval, self.coarse.name()
        )
    }
}

impl AdaptiveParams {
    /// The core parameters for a body of finest level `nmax` and finest cell size `fine_h`.
    pub fn to_core(&self, nmax: u32, fine_h: f64) -> core::AdaptParams {
        let mut p = core::AdaptParams::for_body(nmax, fine_h);
        p.min_level = self.min_level.unwrap_or(p.min_level);
        p.max_level = self.max_level.unwrap_or(p.max_level);
        p.refine_strain = self.refine_strain;
        p.coarsen_strain = self.coarsen_strain;
        p.rate_time = self.rate_time;
        p.coarsen_tolerance = self.coarsen_tolerance.unwrap_or(p.coarsen_tolerance);
        p.max_changes = self.max_changes;
        p.min_change_fraction = self.min_change_fraction;
        p.interval = self.interval;
        p.coarse_material = self.coarse;
        p.fixed_level = self.fixed_level;
        p
    }

    /// The parameters a simulation runs with (every default resolved).
    pub fn from_core(p: &core::AdaptParams) -> Self {
        Self {
            min_level: Some(p.min_level),
            max_level: Some(p.max_level),
            refine_strain: p.refine_strain,
            coarsen_strain: p.coarsen_strain,
            rate_time: p.rate_time,
            coarsen_tolerance: Some(p.coarsen_tolerance),
            max_changes: p.max_changes,
            min_change_fraction: p.min_change_fraction,
            interval: p.interval,
            coarse: p.coarse_material,
            fixed_level: p.fixed_level,
        }
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<AdaptiveParams>()?;
    m.add("COARSE_MATERIALS", core::CoarseMaterial::NAMES.to_vec())?;
    Ok(())
}
