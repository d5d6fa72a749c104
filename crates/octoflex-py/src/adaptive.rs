//! `AdaptiveSimulation`: a body on adaptive mechanical leaves (N_FE). Converts only.
//!
//! Safe to call from any thread as `Simulation` is (see `sync`); the view published after
//! each completed call holds the time, the DOF count and the deformed surface, so those
//! reads never wait for a step in flight (the others take their turn).

use crate::body::Body;
use crate::conversion::{flat_to_array2, rows3, rows_to_array2, vec3};
use crate::errors::{guard, Error};
use crate::info;
use crate::material::Material;
use crate::sync::{Shared, Wait};
use numpy::ndarray::Array1;
use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArray2};
use octoflex_core::adaptivity as ad;
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// The last completed state of an adaptive simulation, for readers on other threads.
pub struct AdaptiveView {
    time: f64,
    dofs: usize,
    surface: Vec<[f64; 3]>,
}

impl AdaptiveView {
    fn of(sim: &ad::AdaptiveSimulation) -> Self {
        Self { time: sim.time(), dofs: sim.dofs(), surface: sim.deformed_surface() }
    }
}

/// A body simulated on adaptive mechanical leaves: leaves refine where the strain (and its
/// rate) is high and merge where it is low, with hysteresis; coarse leaves get their
/// stiffness by condensation of the fine cells (or the fill ratio).
#[pyclass(module = "octoflex._core", frozen)]
pub struct AdaptiveSimulation {
    shared: Shared<ad::AdaptiveSimulation, AdaptiveView>,
}

impl AdaptiveSimulation {
    fn write<T: Send>(&self, py: Python<'_>, wait: Wait, f: impl FnOnce(&mut ad::AdaptiveSimulation) -> Result<T, Error> + Send) -> Result<T, Error> {
        self.shared.write(py, wait, |sim, _spare| AdaptiveView::of(sim), f)
    }

    fn read<T: Send>(&self, py: Python<'_>, f: impl FnOnce(&ad::AdaptiveSimulation) -> T + Send) -> PyResult<T> {
        Ok(self.shared.read(py, Wait::Yes, |sim| Ok(f(sim)))?)
    }
}

#[pymethods]
impl AdaptiveSimulation {
    #[new]
    #[pyo3(signature = (body, material, min_level=None, max_level=None, refine_strain=0.15, coarsen_strain=0.04, rate_time=0.05, coarsen_tolerance=None, max_changes=2000, min_change_fraction=0.02, interval=5, coarse_material="condensation", fixed_level=None, tolerance=1e-6, max_iterations=500, smoother_degree=2))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        body: &Body,
        material: &Material,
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
        tolerance: f64,
        max_iterations: usize,
        smoother_degree: usize,
    ) -> PyResult<Self> {
        let (b, m) = (body.inner.clone(), material.inner);
        let coarse_material = ad::CoarseMaterial::parse(coarse_material)
            .ok_or_else(|| Error::Input(format!("coarse_material must be one of {:?}, got {coarse_material:?}", ad::CoarseMaterial::NAMES)))?;
        if !(tolerance.is_finite() && tolerance > 0.0 && tolerance < 1.0) || max_iterations == 0 {
            return Err(Error::Input(format!("need 0 < tolerance < 1 and max_iterations >= 1, got {tolerance} and {max_iterations}")).into());
        }
        if smoother_degree == 0 || smoother_degree > 8 {
            return Err(Error::Input(format!("smoother_degree must be in 1..=8, got {smoother_degree}; 2 is the default")).into());
        }
        let sim = py.detach(|| {
            guard(|| {
                let nmax = b.max_level();
                let mut p = ad::AdaptParams::for_body(nmax, b.cell_size(nmax));
                p.min_level = min_level.unwrap_or(p.min_level);
                p.max_level = max_level.unwrap_or(p.max_level);
                p.refine_strain = refine_strain;
                p.coarsen_strain = coarsen_strain;
                p.rate_time = rate_time;
                p.coarsen_tolerance = coarsen_tolerance.unwrap_or(p.coarsen_tolerance);
                p.max_changes = max_changes;
                p.min_change_fraction = min_change_fraction;
                p.interval = interval;
                p.coarse_material = coarse_material;
                p.fixed_level = fixed_level;
                let mut s = ad::AdaptiveSimulation::new(b, m, p)?;
                s.cg.tolerance = tolerance;
                s.cg.max_iterations = max_iterations;
                s.multigrid.smoother_degree = smoother_degree;
                Ok(s)
            })
        })?;
        let view = AdaptiveView::of(&sim);
        Ok(Self { shared: Shared::new(sim, view) })
    }

    /// Holds the nodes inside the box `[lo, hi]` (m); returns how many are held now.
    fn fix_box(&self, py: Python<'_>, lo: Vec<f64>, hi: Vec<f64>) -> PyResult<usize> {
        let (lo, hi) = (vec3(&lo, "lo")?, vec3(&hi, "hi")?);
        Ok(self.write(py, Wait::Yes, |sim| Ok(sim.fix_box(lo, hi)?))?)
    }

    fn set_gravity(&self, py: Python<'_>, g: Vec<f64>) -> PyResult<()> {
        let g = vec3(&g, "gravity")?;
        Ok(self.write(py, Wait::Yes, |sim| Ok(sim.set_gravity(g)?))?)
    }

    /// A spring (N/m) from the material point `point` (rest position, m) to `target`; returns its id.
    fn add_spring(&self, py: Python<'_>, point: Vec<f64>, target: Vec<f64>, stiffness: f64) -> PyResult<usize> {
        let (p, t) = (vec3(&point, "point")?, vec3(&target, "target")?);
        Ok(self.write(py, Wait::Yes, |sim| Ok(sim.add_spring(p, t, stiffness)?))?)
    }

    fn set_spring_target(&self, py: Python<'_>, id: usize, target: Vec<f64>) -> PyResult<()> {
        let t = vec3(&target, "target")?;
        Ok(self.write(py, Wait::Yes, |sim| Ok(sim.set_spring_target(id, t)?))?)
    }

    fn remove_spring(&self, py: Python<'_>, id: usize) -> PyResult<()> {
        Ok(self.write(py, Wait::Yes, |sim| Ok(sim.remove_spring(id)?))?)
    }

    /// A constant force (N) at the material point `point` (m).
    fn add_force(&self, py: Python<'_>, point: Vec<f64>, force: Vec<f64>) -> PyResult<()> {
        let (p, f) = (vec3(&point, "point")?, vec3(&force, "force")?);
        Ok(self.write(py, Wait::Yes, |sim| Ok(sim.add_force(p, f)?))?)
    }

    /// Keeps the leaves meeting the box `[lo, hi]` at `level`; returns what changed.
    fn force_level<'py>(&self, py: Python<'py>, lo: Vec<f64>, hi: Vec<f64>, level: u32) -> PyResult<Bound<'py, PyDict>> {
        let (lo, hi) = (vec3(&lo, "lo")?, vec3(&hi, "hi")?);
        let a = self.write(py, Wait::Yes, |sim| Ok(sim.force_level(lo, hi, level)?))?;
        info::adapt(py, &a)
    }

    fn clear_forced_levels(&self, py: Python<'_>) -> PyResult<()> {
        Ok(self.write(py, Wait::Yes, |sim| {
            sim.clear_forced_levels();
            Ok(())
        })?)
    }

    /// Replaces every leaf by the active cells of one level (state carried over).
    fn set_uniform_level(&self, py: Python<'_>, level: u32) -> PyResult<()> {
        Ok(self.write(py, Wait::Yes, |sim| Ok(sim.set_uniform_level(level)?))?)
    }

    /// Refines and merges leaves now; returns what changed (`refined`, `merged`, `jump` (m), ...).
    fn adapt<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let a = self.write(py, Wait::Yes, |sim| Ok(sim.adapt()))?;
        info::adapt(py, &a)
    }

    /// One implicit Euler step of `dt` (s), adapting first every `interval` steps. With
    /// `blocking=False` it raises `BusyError` instead of waiting for another thread's call.
    #[pyo3(signature = (dt, blocking=true))]
    fn step<'py>(&self, py: Python<'py>, dt: f64, blocking: bool) -> PyResult<Bound<'py, PyDict>> {
        let (info, time) = self.write(py, Wait::from_blocking(blocking), |sim| {
            let info = sim.step(dt)?;
            Ok((info, sim.time()))
        })?;
        info::adaptive_step(py, &info, time)
    }

    /// Static equilibrium on the current leaves: dict (iterations, residual, converged, wall_time).
    #[pyo3(signature = (blocking=true))]
    fn solve_static<'py>(&self, py: Python<'py>, blocking: bool) -> PyResult<Bound<'py, PyDict>> {
        let (cg, wall) = self.write(py, Wait::from_blocking(blocking), |sim| {
            let t0 = std::time::Instant::now();
            let cg = sim.solve_static()?;
            Ok((cg, t0.elapsed().as_secs_f64()))
        })?;
        let d = PyDict::new(py);
        d.set_item("wall_time", wall)?;
        d.set_item("iterations", cg.iterations)?;
        d.set_item("residual", cg.relative_residual)?;
        d.set_item("converged", cg.converged)?;
        Ok(d)
    }

    /// Deformed surface vertices, float64 (n, 3) (m), of the last completed step.
    fn deformed_surface<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        rows_to_array2(py, &self.shared.view().surface)
    }

    /// Surface vertex displacements, float64 (n, 3) (m).
    fn surface_displacement<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        Ok(rows_to_array2(py, &self.read(py, |sim| sim.surface_displacement())?))
    }

    /// Displacements at material points given by rest position, float64 (n, 3) -> (n, 3).
    fn probe<'py>(&self, py: Python<'py>, points: PyReadonlyArray2<'_, f64>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let pts = rows3(&points, "points")?;
        if pts.iter().flatten().any(|x| !x.is_finite()) {
            return Err(Error::Input("points must be finite".into()).into());
        }
        Ok(rows_to_array2(py, &self.read(py, |sim| sim.probe(&pts))?))
    }

    /// Displacements of the free nodes, float64 (n, 3).
    fn displacement<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        Ok(flat_to_array2(py, &self.read(py, |sim| sim.displacement().to_vec())?))
    }

    /// Rest positions of the free nodes, float64 (n, 3).
    fn node_positions<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        Ok(rows_to_array2(py, &self.read(py, |sim| sim.free_node_positions())?))
    }

    /// The mechanical leaves: `(levels uint8 (n,), lower corners float64 (n, 3), sizes float64 (n,))`.
    #[allow(clippy::type_complexity)]
    fn leaves<'py>(&self, py: Python<'py>) -> PyResult<(Bound<'py, PyArray1<u8>>, Bound<'py, PyArray2<f64>>, Bound<'py, PyArray1<f64>>)> {
        let l = self.read(py, |sim| sim.leaves())?;
        let levels = Array1::from_vec(l.iter().map(|x| x.0 as u8).collect()).into_pyarray(py);
        let lo: Vec<[f64; 3]> = l.iter().map(|x| x.1).collect();
        let sizes = PyArray1::from_vec(py, l.iter().map(|x| x.2).collect());
        Ok((levels, rows_to_array2(py, &lo), sizes))
    }

    /// Refinement indicator of each leaf (same order as `leaves()`), float64 (n,).
    fn indicators<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        Ok(PyArray1::from_vec(py, self.read(py, |sim| sim.indicators())?))
    }

    /// Kinetic and elastic energy: dict (J).
    fn energies<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let e = self.read(py, |sim| sim.energies())?;
        let d = PyDict::new(py);
        d.set_item("kinetic", e[0])?;
        d.set_item("elastic", e[1])?;
        Ok(d)
    }

    /// DOFs of the multigrid levels after a solve, coarse first.
    fn multigrid_levels(&self, py: Python<'_>) -> PyResult<Vec<usize>> {
        self.read(py, |sim| sim.multigrid_levels())
    }

    /// The body simulated.
    #[getter]
    fn body(&self, py: Python<'_>) -> PyResult<Body> {
        Ok(Body { inner: self.read(py, |sim| sim.body().clone())? })
    }

    /// Always ``"adaptive"`` (PCG with the multigrid of the adaptive leaves).
    #[getter]
    fn basis(&self) -> &'static str {
        "adaptive"
    }

    #[getter]
    fn dofs(&self) -> usize {
        self.shared.view().dofs
    }

    #[getter]
    fn hanging_nodes(&self, py: Python<'_>) -> PyResult<usize> {
        self.read(py, |sim| sim.mesh().hanging_count())
    }

    #[getter]
    fn time(&self) -> f64 {
        self.shared.view().time
    }

    /// Leaf count per level `0..=Nmax`.
    fn level_histogram(&self, py: Python<'_>) -> PyResult<Vec<usize>> {
        self.read(py, |sim| sim.mesh().leaves.histogram())
    }

    #[getter]
    fn coarse_material(&self, py: Python<'_>) -> PyResult<&'static str> {
        self.read(py, |sim| sim.params().coarse_material.name())
    }

    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        self.read(py, |sim| format!("AdaptiveSimulation(dofs={}, leaves={}, levels={:?})", sim.dofs(), sim.mesh().leaves.len(), sim.mesh().leaves.histogram()))
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<AdaptiveSimulation>()?;
    m.add("COARSE_MATERIALS", ad::CoarseMaterial::NAMES.to_vec())?;
    Ok(())
}
