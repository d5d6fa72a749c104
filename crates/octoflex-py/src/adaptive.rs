//! `AdaptiveSimulation`: a body on adaptive mechanical leaves (N_FE). Converts only.

use super::{guard, rows3, to_array2, vec3, Body, Material};
use crate::errors::CoreError;
use numpy::ndarray::{Array1, Array2};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArray2};
use octoflex_core::adaptivity as ad;
use pyo3::prelude::*;
use pyo3::types::PyDict;

fn adapt_dict<'py>(py: Python<'py>, a: &ad::AdaptInfo) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("refined", a.refined)?;
    d.set_item("merged", a.merged)?;
    d.set_item("jump", a.jump)?;
    d.set_item("merges_withdrawn", a.merges_withdrawn)?;
    d.set_item("leaves", a.leaves)?;
    d.set_item("dofs", a.dofs)?;
    d.set_item("wall_time", a.wall_time)?;
    Ok(d)
}

/// A body simulated on adaptive mechanical leaves: leaves refine where the strain (and its
/// rate) is high and merge where it is low, with hysteresis; coarse leaves get their
/// stiffness by condensation of the fine cells (or the fill ratio).
#[pyclass(module = "octoflex._core")]
pub struct AdaptiveSimulation {
    inner: ad::AdaptiveSimulation,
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
        let b = body.inner.clone();
        let inner = guard(py, || {
            let nmax = b.max_level();
            let mut p = ad::AdaptParams::for_body(nmax, b.cell_size(nmax));
            if let Some(l) = min_level {
                p.min_level = l;
            }
            if let Some(l) = max_level {
                p.max_level = l;
            }
            p.refine_strain = refine_strain;
            p.coarsen_strain = coarsen_strain;
            p.rate_time = rate_time;
            if let Some(t) = coarsen_tolerance {
                p.coarsen_tolerance = t;
            }
            p.max_changes = max_changes;
            p.min_change_fraction = min_change_fraction;
            p.interval = interval;
            p.coarse_material = ad::CoarseMaterial::parse(coarse_material).ok_or_else(|| {
                CoreError::Input(format!("coarse_material must be one of {:?}, got {coarse_material:?}", ad::CoarseMaterial::NAMES))
            })?;
            p.fixed_level = fixed_level;
            if !(tolerance.is_finite() && tolerance > 0.0 && tolerance < 1.0) || max_iterations == 0 {
                return Err(CoreError::Input(format!("need 0 < tolerance < 1 and max_iterations >= 1, got {tolerance} and {max_iterations}")));
            }
            let mut s = py.detach(|| ad::AdaptiveSimulation::new(b, material.inner, p)).map_err(CoreError::Adaptive)?;
            s.cg.tolerance = tolerance;
            s.cg.max_iterations = max_iterations;
            if smoother_degree == 0 || smoother_degree > 8 {
                return Err(CoreError::Input(format!("smoother_degree must be in 1..=8, got {smoother_degree}; 2 is the default")));
            }
            s.multigrid.smoother_degree = smoother_degree;
            Ok(s)
        })?;
        Ok(Self { inner })
    }

    /// Holds the nodes inside the box `[lo, hi]` (m); returns how many are held now.
    fn fix_box(&mut self, py: Python<'_>, lo: Vec<f64>, hi: Vec<f64>) -> PyResult<usize> {
        guard(py, || {
            let (lo, hi) = (vec3(&lo, "lo")?, vec3(&hi, "hi")?);
            py.detach(|| self.inner.fix_box(lo, hi)).map_err(CoreError::Adaptive)
        })
    }

    fn set_gravity(&mut self, py: Python<'_>, g: Vec<f64>) -> PyResult<()> {
        guard(py, || self.inner.set_gravity(vec3(&g, "gravity")?).map_err(CoreError::Adaptive))
    }

    /// A spring (N/m) from the material point `point` (rest position, m) to `target`; returns its id.
    fn add_spring(&mut self, py: Python<'_>, point: Vec<f64>, target: Vec<f64>, stiffness: f64) -> PyResult<usize> {
        guard(py, || self.inner.add_spring(vec3(&point, "point")?, vec3(&target, "target")?, stiffness).map_err(CoreError::Adaptive))
    }

    fn set_spring_target(&mut self, py: Python<'_>, id: usize, target: Vec<f64>) -> PyResult<()> {
        guard(py, || self.inner.set_spring_target(id, vec3(&target, "target")?).map_err(CoreError::Adaptive))
    }

    fn remove_spring(&mut self, py: Python<'_>, id: usize) -> PyResult<()> {
        guard(py, || self.inner.remove_spring(id).map_err(CoreError::Adaptive))
    }

    /// A constant force (N) at the material point `point` (m).
    fn add_force(&mut self, py: Python<'_>, point: Vec<f64>, force: Vec<f64>) -> PyResult<()> {
        guard(py, || self.inner.add_force(vec3(&point, "point")?, vec3(&force, "force")?).map_err(CoreError::Adaptive))
    }

    /// Keeps the leaves meeting the box `[lo, hi]` at `level`; returns what changed.
    fn force_level<'py>(&mut self, py: Python<'py>, lo: Vec<f64>, hi: Vec<f64>, level: u32) -> PyResult<Bound<'py, PyDict>> {
        let a = guard(py, || {
            let (lo, hi) = (vec3(&lo, "lo")?, vec3(&hi, "hi")?);
            py.detach(|| self.inner.force_level(lo, hi, level)).map_err(CoreError::Adaptive)
        })?;
        adapt_dict(py, &a)
    }

    fn clear_forced_levels(&mut self) {
        self.inner.clear_forced_levels();
    }

    /// Replaces every leaf by the active cells of one level (state carried over).
    fn set_uniform_level(&mut self, py: Python<'_>, level: u32) -> PyResult<()> {
        guard(py, || py.detach(|| self.inner.set_uniform_level(level)).map_err(CoreError::Adaptive))
    }

    /// Refines and merges leaves now; returns what changed (`refined`, `merged`, `jump` (m), ...).
    fn adapt<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let a = guard(py, || Ok(py.detach(|| self.inner.adapt())))?;
        adapt_dict(py, &a)
    }

    /// One implicit Euler step of `dt` (s), adapting first every `interval` steps.
    fn step<'py>(&mut self, py: Python<'py>, dt: f64) -> PyResult<Bound<'py, PyDict>> {
        let info = guard(py, || py.detach(|| self.inner.step(dt)).map_err(CoreError::Adaptive))?;
        let d = PyDict::new(py);
        d.set_item("iterations", info.iterations)?;
        d.set_item("residual", info.relative_residual)?;
        d.set_item("converged", info.converged)?;
        d.set_item("dofs", info.dofs)?;
        d.set_item("leaves", info.leaves)?;
        d.set_item("solve_time", info.solve_time)?;
        d.set_item("adapt_time", info.adapt_time)?;
        d.set_item("wall_time", info.wall_time)?;
        d.set_item("time", self.inner.time())?;
        d.set_item("adapt", info.adapt.as_ref().map(|a| adapt_dict(py, a)).transpose()?)?;
        Ok(d)
    }

    /// Static equilibrium on the current leaves.
    fn solve_static<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let t0 = std::time::Instant::now();
        let info = guard(py, || py.detach(|| self.inner.solve_static()).map_err(CoreError::Adaptive))?;
        let d = PyDict::new(py);
        d.set_item("wall_time", t0.elapsed().as_secs_f64())?;
        d.set_item("iterations", info.iterations)?;
        d.set_item("residual", info.relative_residual)?;
        d.set_item("converged", info.converged)?;
        Ok(d)
    }

    /// Deformed surface vertices, float64 (n, 3) (m).
    fn deformed_surface<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        to_array2(py, self.inner.deformed_surface())
    }

    /// Surface vertex displacements, float64 (n, 3) (m).
    fn surface_displacement<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        to_array2(py, self.inner.surface_displacement())
    }

    /// Displacements at material points given by rest position, float64 (n, 3) -> (n, 3).
    fn probe<'py>(&self, py: Python<'py>, points: PyReadonlyArray2<'_, f64>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let pts = guard(py, || {
            let p = rows3(&points, "points")?;
            if p.iter().flatten().any(|x| !x.is_finite()) {
                return Err(CoreError::Input("points must be finite".into()));
            }
            Ok(p)
        })?;
        Ok(to_array2(py, self.inner.probe(&pts)))
    }

    /// Displacements of the free nodes, float64 (n, 3).
    fn displacement<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        super::flat_to_array2(py, self.inner.displacement())
    }

    /// Rest positions of the free nodes, float64 (n, 3).
    fn node_positions<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        to_array2(py, self.inner.free_node_positions())
    }

    /// The mechanical leaves: `(levels uint8 (n,), lower corners float64 (n, 3), sizes float64 (n,))`.
    fn leaves<'py>(&self, py: Python<'py>) -> (Bound<'py, PyArray1<u8>>, Bound<'py, PyArray2<f64>>, Bound<'py, PyArray1<f64>>) {
        let l = self.inner.leaves();
        let levels = Array1::from_vec(l.iter().map(|x| x.0 as u8).collect()).into_pyarray(py);
        let lo: Vec<f64> = l.iter().flat_map(|x| x.1).collect();
        let lo = Array2::from_shape_vec((l.len(), 3), lo).expect("shape").into_pyarray(py);
        let sizes = PyArray1::from_vec(py, l.iter().map(|x| x.2).collect());
        (levels, lo, sizes)
    }

    /// Refinement indicator of each leaf (same order as `leaves()`), float64 (n,).
    fn indicators<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_vec(py, self.inner.indicators())
    }

    /// Kinetic and elastic energy: dict (J).
    fn energies<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let e = self.inner.energies();
        let d = PyDict::new(py);
        d.set_item("kinetic", e[0])?;
        d.set_item("elastic", e[1])?;
        Ok(d)
    }

    /// DOFs of the multigrid levels after a solve, coarse first.
    fn multigrid_levels(&self) -> Vec<usize> {
        self.inner.multigrid_levels()
    }

    /// The body simulated.
    #[getter]
    fn body(&self) -> Body {
        Body { inner: self.inner.body().clone() }
    }

    /// Always ``"adaptive"`` (PCG with the multigrid of the adaptive leaves).
    #[getter]
    fn basis(&self) -> &'static str {
        "adaptive"
    }

    #[getter]
    fn dofs(&self) -> usize {
        self.inner.dofs()
    }

    #[getter]
    fn hanging_nodes(&self) -> usize {
        self.inner.mesh().hanging_count()
    }

    #[getter]
    fn time(&self) -> f64 {
        self.inner.time()
    }

    /// Leaf count per level `0..=Nmax`.
    fn level_histogram(&self) -> Vec<usize> {
        self.inner.mesh().leaves.histogram()
    }

    #[getter]
    fn coarse_material(&self) -> &'static str {
        self.inner.params().coarse_material.name()
    }

    fn __repr__(&self) -> String {
        format!("AdaptiveSimulation(dofs={}, leaves={}, levels={:?})", self.inner.dofs(), self.inner.mesh().leaves.len(), self.inner.mesh().leaves.histogram())
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<AdaptiveSimulation>()?;
    m.add("COARSE_MATERIALS", ad::CoarseMaterial::NAMES.to_vec())?;
    Ok(())
}
