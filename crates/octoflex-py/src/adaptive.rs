//! `AdaptiveParams`: the parameters of adaptive mechanical leaves, passed to
//! `Simulation(..., adaptive=AdaptiveParams(...))`, and the `Simulation` methods on the
//! leaves (adapt, force_level, leaves, leaf_edges, ...). Converts only.

use crate::conversion::{rows_to_array2, vec3};
use crate::errors::Error;
use crate::info;
use crate::simulation::Simulation;
use crate::sync::Wait;
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray1, PyArray2};
use pyo3::types::PyDict;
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

#[pymethods]
impl Simulation {
    /// The adaptive leaves' parameters (every default resolved), or None on the uniform level.
    #[getter]
    fn adaptive(&self, py: Python<'_>) -> PyResult<Option<AdaptiveParams>> {
        Ok(self.read(py, |sim| Ok(sim.adaptive_params().map(AdaptiveParams::from_core)))?)
    }

    /// Switches adaptive leaves on (`AdaptiveParams`) or off (`None`), the state carried over.
    #[setter]
    fn set_adaptive(&self, py: Python<'_>, params: Option<PyRef<'_, AdaptiveParams>>) -> PyResult<()> {
        let params = params.map(|a| a.clone());
        Ok(self.write(py, Wait::Yes, |sim| {
            let nmax = sim.body().max_level();
            Ok(sim.set_adaptive(params.map(|a| a.to_core(nmax, sim.body().cell_size(nmax))))?)
        })?)
    }

    /// Refines and merges the adaptive leaves now: dict (`refined`, `merged`, `jump` (m), ...).
    fn adapt<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let a = self.write(py, Wait::Yes, |sim| Ok(sim.adapt()))?;
        info::adapt(py, &a)
    }

    /// Keeps the adaptive leaves meeting the box `[lo, hi]` (m) at `level`: dict of what changed.
    fn force_level<'py>(&self, py: Python<'py>, lo: Vec<f64>, hi: Vec<f64>, level: u32) -> PyResult<Bound<'py, PyDict>> {
        let (lo, hi) = (vec3(&lo, "lo")?, vec3(&hi, "hi")?);
        let a = self.write(py, Wait::Yes, |sim| Ok(sim.force_level(lo, hi, level)?))?;
        info::adapt(py, &a)
    }

    /// Forgets the regions given to `force_level` (fixed boxes and loads keep theirs).
    fn clear_forced_levels(&self, py: Python<'_>) -> PyResult<()> {
        Ok(self.write(py, Wait::Yes, |sim| {
            sim.clear_forced_levels();
            Ok(())
        })?)
    }

    /// The mechanical leaves: `(levels uint8 (n,), lower corners float64 (n, 3), sizes
    /// float64 (n,))` (on the uniform level every fine cell).
    #[allow(clippy::type_complexity)]
    fn leaves<'py>(&self, py: Python<'py>) -> PyResult<(Bound<'py, PyArray1<u8>>, Bound<'py, PyArray2<f64>>, Bound<'py, PyArray1<f64>>)> {
        let l = self.read(py, |sim| Ok(sim.leaves()))?;
        let levels = PyArray1::from_vec(py, l.iter().map(|x| x.0 as u8).collect());
        let lo: Vec<[f64; 3]> = l.iter().map(|x| x.1).collect();
        let sizes = PyArray1::from_vec(py, l.iter().map(|x| x.2).collect());
        Ok((levels, rows_to_array2(py, &lo), sizes))
    }

    /// Leaf count per level `0..=Nmax`.
    fn level_histogram(&self, py: Python<'_>) -> PyResult<Vec<usize>> {
        Ok(self.read(py, |sim| {
            let mut h = vec![0; sim.body().max_level() as usize + 1];
            for l in sim.leaves() {
                h[l.0 as usize] += 1;
            }
            Ok(h)
        })?)
    }

    /// Refinement indicator of each adaptive leaf (the order of `leaves()`), float64 (n,).
    fn indicators<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        Ok(PyArray1::from_vec(py, self.read(py, |sim| Ok(sim.indicators()))?))
    }

    /// Hanging nodes of the adaptive leaves (corners on a coarser leaf's edge or face).
    #[getter]
    fn hanging_nodes(&self, py: Python<'_>) -> PyResult<usize> {
        Ok(self.read(py, |sim| Ok(sim.discretization().mesh().map_or(0, |m| m.hanging_count())))?)
    }

    /// Rest positions of the DOF nodes (the rows of `displacement`), float64 (n, 3).
    fn node_positions<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let p = self.read(py, |sim| Ok((0..sim.dofs() / 3).map(|i| sim.node_position(i)).collect::<Vec<_>>()))?;
        Ok(rows_to_array2(py, &p))
    }

    /// Corner nodes of the mechanical leaves, float64 (n, 3) (m): at rest or `deformed`.
    #[pyo3(signature = (deformed=true))]
    fn corner_positions<'py>(&self, py: Python<'py>, deformed: bool) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let p = self.read(py, |sim| Ok(sim.corner_positions(deformed)))?;
        Ok(rows_to_array2(py, &p))
    }

    /// The leaves' edges, each once: int64 (m, 3) of (corner a, corner b, level), over the
    /// rows of `corner_positions()`.
    fn leaf_edges<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<i64>>> {
        let e = self.read(py, |sim| Ok(sim.leaf_edges()))?;
        let flat: Vec<i64> = e.iter().flat_map(|x| x.map(|v| v as i64)).collect();
        Ok(Array2::from_shape_vec((e.len(), 3), flat).expect("shape").into_pyarray(py))
    }

}
