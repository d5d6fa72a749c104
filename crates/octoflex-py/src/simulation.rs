//! `Simulation`: a body, a material, constraints, loads and the state (u, v, t).
//!
//! Safe to call from any thread (see `sync`): calls that use the core simulation take
//! their turn with the GIL released; reads of the state (`time`, `displacement`,
//! `velocity`, `deformed_surface`, `probe`, `energies`, the surfaces for a camera) come
//! from the view published after the last completed call and never wait for a step.
//! The methods on obstacles and contact are in `contact.rs`, those on adaptive leaves in
//! `adaptive.rs` (more `#[pymethods]` blocks of this class).

use crate::adaptive::AdaptiveParams;
use crate::body::Body;
use crate::conversion::{self as conv, flat_to_array2, rows_to_array2, vec3};
use crate::errors::{guard, Error};
use crate::info;
use crate::material::Material;
use crate::sync::{Shared, Wait};
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArray2};
use octoflex_core as core;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};
use std::sync::atomic::{AtomicBool, Ordering};

/// A body, a material, constraints, loads and the state (u, v, t).
#[pyclass(module = "octoflex._core", frozen)]
pub struct Simulation {
    shared: Shared<core::Simulation, core::StateView>,
    /// Set by the first `energies()`: from then on every published view carries them.
    energies: AtomicBool,
}

impl Simulation {
    fn from_core(sim: core::Simulation) -> Self {
        let view = sim.view(false);
        Self { shared: Shared::new(sim, view), energies: AtomicBool::new(false) }
    }

    /// A call that may change the state: waits its turn (or not), then publishes a view.
    pub(crate) fn write<T: Send>(&self, py: Python<'_>, wait: Wait, f: impl FnOnce(&mut core::Simulation) -> Result<T, Error> + Send) -> Result<T, Error> {
        self.shared.write(py, wait, |sim, spare| self.publish(sim, spare), f)
    }

    /// The view of `sim` to publish after a call (`spare` refreshed in place when given).
    pub(crate) fn publish(&self, sim: &core::Simulation, spare: Option<core::StateView>) -> core::StateView {
        let energies = self.energies.load(Ordering::Relaxed);
        match spare {
            Some(mut view) => {
                sim.refresh_view(&mut view, energies);
                view
            }
            None => sim.view(energies),
        }
    }

    pub(crate) fn shared(&self) -> &Shared<core::Simulation, core::StateView> {
        &self.shared
    }

    /// A call that reads the core simulation without changing its state.
    pub(crate) fn read<T: Send>(&self, py: Python<'_>, f: impl FnOnce(&core::Simulation) -> Result<T, Error> + Send) -> Result<T, Error> {
        self.shared.read(py, Wait::Yes, |sim| f(sim))
    }

    /// Changes the solver parameters through `edit`.
    fn edit_solver(&self, py: Python<'_>, edit: impl FnOnce(&mut core::SolverParams) + Send) -> PyResult<()> {
        Ok(self.write(py, Wait::Yes, |sim| {
            let mut p = sim.solver;
            edit(&mut p);
            Ok(sim.set_solver(p)?)
        })?)
    }
}

#[pymethods]
impl Simulation {
    #[new]
    #[pyo3(signature = (body, material, basis="multigrid", tolerance=1e-8, max_iterations=1000, gravity=None, law="corotational", strict=false, adaptive=None, regions=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(py: Python<'_>, body: &Body, material: &Material, basis: &str, tolerance: f64, max_iterations: usize, gravity: Option<Vec<f64>>, law: &str, strict: bool, adaptive: Option<PyRef<'_, AdaptiveParams>>, regions: Option<Bound<'_, PyDict>>) -> PyResult<Self> {
        let (b, m) = (body.inner.clone(), material.inner);
        let regions = crate::regions::from_dict(regions.as_ref())?;
        let basis = conv::basis(basis)?;
        let law = conv::law(law)?;
        let adaptive = adaptive.map(|a| a.clone());
        let gravity = gravity.map(|g| vec3(&g, "gravity")).transpose()?;
        let sim = py.detach(|| {
            guard(|| {
                let mut sim = core::Simulation::with_materials(b, m, &regions)?;
                sim.set_solver(core::SolverParams { basis, tolerance, max_iterations, strict, ..Default::default() })?;
                if let Some(g) = gravity {
                    sim.set_gravity(g)?;
                }
                sim.set_law(law);
                if let Some(a) = adaptive {
                    let nmax = sim.body().max_level();
                    sim.set_adaptive(Some(a.to_core(nmax, sim.body().cell_size(nmax))))?;
                }
                Ok(sim)
            })
        })?;
        Ok(Self::from_core(sim))
    }

    /// The full state (body, material, constraints, loads, springs, solver, displacement,
    /// velocity, warm start, time) as bytes; ``Simulation.from_bytes`` restores it so that
    /// continuing gives bit-for-bit the same trajectory. ``octoflex.save_state`` writes it
    /// to a file.
    fn to_bytes<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        let b = self.read(py, |sim| Ok(sim.to_bytes()))?;
        Ok(PyBytes::new(py, &b))
    }

    /// Restores a simulation saved by ``to_bytes``; truncated or corrupted data raises
    /// ``StateFileError``.
    #[staticmethod]
    fn from_bytes(py: Python<'_>, data: &[u8]) -> PyResult<Self> {
        let sim = py.detach(|| guard(|| Ok(core::Simulation::from_bytes(data)?)))?;
        Ok(Self::from_core(sim))
    }

    /// The body.
    #[getter]
    fn body(&self) -> Body {
        Body { inner: self.shared.view().body().clone() }
    }

    /// The material; assigning one re-assembles the operators.
    #[getter]
    fn material(&self, py: Python<'_>) -> PyResult<Material> {
        Ok(Material { inner: self.read(py, |sim| Ok(*sim.material()))? })
    }
    #[setter]
    fn set_material(&self, py: Python<'_>, m: &Material) -> PyResult<()> {
        let m = m.inner;
        Ok(self.write(py, Wait::Yes, |sim| Ok(sim.set_material(m)?))?)
    }

    /// Materials of labels of the body, `{label: Material}` (E, ν, density; the damping and
    /// the law are the body's); assigning a mapping replaces them (`{}`: one material).
    #[getter]
    fn regions<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let r = self.read(py, |sim| Ok(sim.regions().to_vec()))?;
        crate::regions::to_dict(py, &r)
    }
    #[setter]
    fn set_regions(&self, py: Python<'_>, regions: Bound<'_, PyDict>) -> PyResult<()> {
        let r = crate::regions::from_dict(Some(&regions))?;
        Ok(self.write(py, Wait::Yes, |sim| Ok(sim.set_regions(&r)?))?)
    }

    /// Every label of the body with its cells' material (its region's or the default).
    #[getter]
    fn materials<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let m = self.read(py, |sim| Ok(crate::regions::per_label(sim)))?;
        crate::regions::to_dict(py, &m)
    }

    /// Constitutive law: "linear", "corotational" or "neo_hookean".
    #[getter]
    fn law(&self, py: Python<'_>) -> PyResult<&'static str> {
        Ok(self.read(py, |sim| Ok(sim.law().name()))?)
    }
    #[setter]
    fn set_law(&self, py: Python<'_>, law: &str) -> PyResult<()> {
        let law = conv::law(law)?;
        Ok(self.write(py, Wait::Yes, |sim| {
            sim.set_law(law);
            Ok(())
        })?)
    }

    /// How BPX / multigrid follow a nonlinear law's tangent: "corotated" (default: the
    /// linear hierarchy follows the rotations, its coarse operators re-rotated cell by cell
    /// at every step) or "rebuild" (the reference: rebuilt from the assembled tangent at
    /// every linearisation).
    #[getter]
    fn tangent_preconditioner(&self, py: Python<'_>) -> PyResult<&'static str> {
        Ok(self.read(py, |sim| Ok(sim.tangent_preconditioner().name()))?)
    }
    #[setter]
    fn set_tangent_preconditioner(&self, py: Python<'_>, mode: &str) -> PyResult<()> {
        let mode = conv::tangent_preconditioner(mode)?;
        Ok(self.write(py, Wait::Yes, |sim| {
            sim.set_tangent_preconditioner(mode);
            Ok(())
        })?)
    }

    /// Newton settings of nonlinear static solves: relative residual target, iteration
    /// limit, backtracking line search.
    #[pyo3(signature = (tolerance=1e-6, max_iterations=100, line_search=true))]
    fn set_newton(&self, py: Python<'_>, tolerance: f64, max_iterations: usize, line_search: bool) -> PyResult<()> {
        Ok(self.write(py, Wait::Yes, |sim| Ok(sim.set_newton_params(core::NewtonParams { tolerance, max_iterations, line_search })?))?)
    }

    /// Elastic nodal forces of the current law at the current displacement, (n, 3).
    fn elastic_force<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        Ok(flat_to_array2(py, &self.read(py, |sim| Ok(sim.elastic_force()))?))
    }

    /// Cells with `det F <= 0` at the current displacement.
    fn inverted_cells(&self, py: Python<'_>) -> PyResult<usize> {
        Ok(self.read(py, |sim| Ok(sim.inverted_cells()))?)
    }

    /// Basis / preconditioner name: "nodal", "jacobi" or "hierarchical".
    #[getter]
    fn basis(&self, py: Python<'_>) -> PyResult<&'static str> {
        Ok(self.read(py, |sim| Ok(sim.solver.basis.name()))?)
    }
    #[setter]
    fn set_basis(&self, py: Python<'_>, basis: &str) -> PyResult<()> {
        let basis = conv::basis(basis)?;
        self.edit_solver(py, |p| p.basis = basis)
    }
    #[getter]
    fn tolerance(&self, py: Python<'_>) -> PyResult<f64> {
        Ok(self.read(py, |sim| Ok(sim.solver.tolerance))?)
    }
    #[setter]
    fn set_tolerance(&self, py: Python<'_>, t: f64) -> PyResult<()> {
        self.edit_solver(py, |p| p.tolerance = t)
    }
    #[getter]
    fn max_iterations(&self, py: Python<'_>) -> PyResult<usize> {
        Ok(self.read(py, |sim| Ok(sim.solver.max_iterations))?)
    }
    #[setter]
    fn set_max_iterations(&self, py: Python<'_>, n: usize) -> PyResult<()> {
        self.edit_solver(py, |p| p.max_iterations = n)
    }
    /// Dynamic steps: CG starts from the energy-optimal combination of the last this many
    /// steps' velocity changes (0: from the last one as is; default 2, at most 8).
    #[getter]
    fn warm_start_history(&self, py: Python<'_>) -> PyResult<usize> {
        Ok(self.read(py, |sim| Ok(sim.solver.warm_start_history))?)
    }
    #[setter]
    fn set_warm_start_history(&self, py: Python<'_>, k: usize) -> PyResult<()> {
        self.edit_solver(py, |p| p.warm_start_history = k)
    }
    /// Strict mode: a step whose CG stops at `max_iterations` above the tolerance raises
    /// `ConvergenceError` (the step rejected, the state kept) instead of returning
    /// `converged: False`. No effect with `tolerance = 0`.
    #[getter]
    fn strict(&self, py: Python<'_>) -> PyResult<bool> {
        Ok(self.read(py, |sim| Ok(sim.solver.strict))?)
    }
    #[setter]
    fn set_strict(&self, py: Python<'_>, strict: bool) -> PyResult<()> {
        self.edit_solver(py, |p| p.strict = strict)
    }
    /// A failed step (non-finite, stopped at its cap above `retry_residual`, or Neo-Hookean
    /// cells inverted beyond `max_inverted_fraction`) is retried as up to
    /// `2**max_substep_depth` substeps (default 4; 0 turns the retry off; at most 12).
    #[getter]
    fn max_substep_depth(&self, py: Python<'_>) -> PyResult<u32> {
        Ok(self.read(py, |sim| Ok(sim.solver.max_substep_depth))?)
    }
    #[setter]
    fn set_max_substep_depth(&self, py: Python<'_>, depth: u32) -> PyResult<()> {
        self.edit_solver(py, |p| p.max_substep_depth = depth)
    }
    /// Relative residual above which a step stopped at `max_iterations` is retried in
    /// substeps (default 1e-2; between the tolerance and this it is accepted, not converged).
    #[getter]
    fn retry_residual(&self, py: Python<'_>) -> PyResult<f64> {
        Ok(self.read(py, |sim| Ok(sim.solver.retry_residual))?)
    }
    #[setter]
    fn set_retry_residual(&self, py: Python<'_>, r: f64) -> PyResult<()> {
        self.edit_solver(py, |p| p.retry_residual = r)
    }
    /// Neo-Hookean: the fraction of cells a step may leave inverted (at a Gauss point, more
    /// than at its start) before it is retried in substeps (default 0.01).
    #[getter]
    fn max_inverted_fraction(&self, py: Python<'_>) -> PyResult<f64> {
        Ok(self.read(py, |sim| Ok(sim.solver.max_inverted_fraction))?)
    }
    #[setter]
    fn set_max_inverted_fraction(&self, py: Python<'_>, f: f64) -> PyResult<()> {
        self.edit_solver(py, |p| p.max_inverted_fraction = f)
    }

    /// Gravity acceleration (m/s²), (3,).
    #[getter]
    fn gravity(&self, py: Python<'_>) -> PyResult<Vec<f64>> {
        Ok(self.read(py, |sim| Ok(sim.gravity().to_vec()))?)
    }
    #[setter]
    fn set_gravity(&self, py: Python<'_>, g: Vec<f64>) -> PyResult<()> {
        let g = vec3(&g, "gravity")?;
        Ok(self.write(py, Wait::Yes, |sim| Ok(sim.set_gravity(g)?))?)
    }

    /// Number of nodal DOFs (3 × nodes).
    #[getter]
    fn dofs(&self) -> usize {
        self.shared.view().dofs()
    }

    /// Simulated time (s) after the last completed step.
    #[getter]
    fn time(&self) -> f64 {
        self.shared.view().time()
    }

    /// Nodal displacements, float64 (n, 3) (a copy).
    #[getter]
    fn displacement<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        flat_to_array2(py, self.shared.view().displacement())
    }

    /// Nodal velocities, float64 (n, 3) (a copy).
    #[getter]
    fn velocity<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        flat_to_array2(py, self.shared.view().velocity())
    }

    /// Sets displacement and velocity (both float64 (n, 3)) and time.
    #[pyo3(signature = (displacement, velocity, time=0.0))]
    fn set_state(&self, py: Python<'_>, displacement: PyReadonlyArray2<'_, f64>, velocity: PyReadonlyArray2<'_, f64>, time: f64) -> PyResult<()> {
        let u = conv::flat3(&displacement, "displacement")?;
        let v = conv::flat3(&velocity, "velocity")?;
        Ok(self.write(py, Wait::Yes, |sim| {
            if u.len() != sim.dofs() || v.len() != sim.dofs() {
                return Err(Error::Input(format!("displacement and velocity must have shape ({}, 3), one row per node: pass arrays shaped like sim.displacement", sim.dofs() / 3)));
            }
            Ok(sim.set_state(&u, &v, time)?)
        })?)
    }

    /// The last velocity change, float64 (n, 3): the next step's CG initial guess (with
    /// `warm_start_history` > 0, the latest vector its start combines).
    #[getter]
    fn warm_start<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        Ok(flat_to_array2(py, &self.read(py, |sim| Ok(sim.warm_start().to_vec()))?))
    }

    /// Sets the next step's CG initial guess, float64 (n, 3) (``set_state`` zeroes it; with
    /// `warm_start_history` > 0 it replaces the history: the step starts from its
    /// energy-optimal multiple).
    fn set_warm_start(&self, py: Python<'_>, values: PyReadonlyArray2<'_, f64>) -> PyResult<()> {
        let w = conv::flat3(&values, "values")?;
        Ok(self.write(py, Wait::Yes, |sim| Ok(sim.set_warm_start(&w)?))?)
    }

    /// Zero displacement and velocity, time 0 (constraints and loads are kept).
    fn reset(&self, py: Python<'_>) -> PyResult<()> {
        Ok(self.write(py, Wait::Yes, |sim| {
            sim.reset();
            Ok(())
        })?)
    }

    /// Fixes every node whose rest position is in the closed box `[lo, hi]`.
    /// `axes` is a subset of "xyz". Returns the number of nodes fixed; an empty selection
    /// raises `InputError` (pass `allow_empty=True` to accept it).
    #[pyo3(signature = (lo, hi, axes="xyz", displacement=None, allow_empty=false))]
    fn fix_box(&self, py: Python<'_>, lo: Vec<f64>, hi: Vec<f64>, axes: &str, displacement: Option<Vec<f64>>, allow_empty: bool) -> PyResult<usize> {
        let (lo, hi, axes) = (vec3(&lo, "lo")?, vec3(&hi, "hi")?, conv::axes(axes)?);
        let value = displacement.map(|d| vec3(&d, "displacement")).transpose()?.unwrap_or([0.0; 3]);
        Ok(self.write(py, Wait::Yes, |sim| Ok(sim.fix_box(lo, hi, axes, value, allow_empty)?))?)
    }

    /// Fixes nodes by index (int array (k,)).
    #[pyo3(signature = (nodes, axes="xyz", displacement=None))]
    fn fix_nodes(&self, py: Python<'_>, nodes: PyReadonlyArray1<'_, i64>, axes: &str, displacement: Option<Vec<f64>>) -> PyResult<()> {
        let nodes = conv::indices(&nodes, |i| format!("node index {i} is negative: node indices are 0-based rows of body.node_positions()"))?;
        let axes = conv::axes(axes)?;
        let value = displacement.map(|d| vec3(&d, "displacement")).transpose()?.unwrap_or([0.0; 3]);
        Ok(self.write(py, Wait::Yes, |sim| Ok(sim.fix_nodes(&nodes, axes, value)?))?)
    }

    /// Fixes the nodes of the cells holding the given surface vertices (int array (k,)).
    /// Returns the number of nodes fixed.
    #[pyo3(signature = (vertices, axes="xyz"))]
    fn fix_surface_vertices(&self, py: Python<'_>, vertices: PyReadonlyArray1<'_, i64>, axes: &str) -> PyResult<usize> {
        let vertices = conv::indices(&vertices, |_| "surface vertex indices must be >= 0: they are 0-based rows of body.surface_vertices".into())?;
        let axes = conv::axes(axes)?;
        Ok(self.write(py, Wait::Yes, |sim| {
            let nodes = sim.nodes_of_surface_vertices(&vertices)?;
            sim.fix_nodes(&nodes, axes, [0.0; 3])?;
            Ok(nodes.len())
        })?)
    }

    /// Releases all fixed nodes.
    fn clear_constraints(&self, py: Python<'_>) -> PyResult<()> {
        Ok(self.write(py, Wait::Yes, |sim| {
            sim.clear_constraints();
            Ok(())
        })?)
    }

    /// Boolean mask of fixed DOFs, (n, 3).
    fn fixed_mask<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<bool>>> {
        let f = self.read(py, |sim| Ok(sim.constraints().fixed.clone()))?;
        Ok(Array2::from_shape_vec((f.len() / 3, 3), f).expect("3 per node").into_pyarray(py))
    }

    /// Adds a constant force (N) at a point of the body (trilinear weights of its cell).
    fn add_force(&self, py: Python<'_>, point: Vec<f64>, force: Vec<f64>) -> PyResult<()> {
        let (p, f) = (vec3(&point, "point")?, vec3(&force, "force")?);
        Ok(self.write(py, Wait::Yes, |sim| Ok(sim.add_force(p, f)?))?)
    }

    /// Adds a constant force (N) at a surface vertex.
    fn add_surface_force(&self, py: Python<'_>, vertex: usize, force: Vec<f64>) -> PyResult<()> {
        let f = vec3(&force, "force")?;
        Ok(self.write(py, Wait::Yes, |sim| Ok(sim.add_surface_force(vertex, f)?))?)
    }

    /// Removes all point forces.
    fn clear_forces(&self, py: Python<'_>) -> PyResult<()> {
        Ok(self.write(py, Wait::Yes, |sim| {
            sim.clear_forces();
            Ok(())
        })?)
    }

    /// Adds a spring (N/m) from a material point to a target; returns its id.
    fn add_spring(&self, py: Python<'_>, point: Vec<f64>, target: Vec<f64>, stiffness: f64) -> PyResult<usize> {
        let (p, t) = (vec3(&point, "point")?, vec3(&target, "target")?);
        Ok(self.write(py, Wait::Yes, |sim| Ok(sim.add_spring(p, t, stiffness)?))?)
    }

    /// Adds a spring from a surface vertex to a target; returns its id.
    fn add_surface_spring(&self, py: Python<'_>, vertex: usize, target: Vec<f64>, stiffness: f64) -> PyResult<usize> {
        let t = vec3(&target, "target")?;
        Ok(self.write(py, Wait::Yes, |sim| Ok(sim.add_surface_spring(vertex, t, stiffness)?))?)
    }

    /// Moves a spring's target.
    fn set_spring_target(&self, py: Python<'_>, spring: usize, target: Vec<f64>) -> PyResult<()> {
        let t = vec3(&target, "target")?;
        Ok(self.write(py, Wait::Yes, |sim| Ok(sim.set_spring_target(spring, t)?))?)
    }

    /// Removes a spring.
    fn remove_spring(&self, py: Python<'_>, spring: usize) -> PyResult<()> {
        Ok(self.write(py, Wait::Yes, |sim| Ok(sim.remove_spring(spring)?))?)
    }

    /// Current position of a spring's anchor point, (3,).
    fn spring_anchor(&self, py: Python<'_>, spring: usize) -> PyResult<Vec<f64>> {
        Ok(self.read(py, |sim| Ok(sim.spring_anchor(spring)?.to_vec()))?)
    }

    /// Static equilibrium `K u = f` by CG (warm start from the current displacement).
    /// Returns a dict (iterations, residual, converged, wall_time, residual_history,
    /// preconditioner_setup, newton_iterations, newton_residuals, inverted_cells); raises
    /// `ConvergenceError` when the tolerance is not reached. With `blocking=False` it raises
    /// `BusyError` instead of waiting while another thread uses the simulation.
    #[pyo3(signature = (blocking=true))]
    fn solve_static<'py>(&self, py: Python<'py>, blocking: bool) -> PyResult<Bound<'py, PyDict>> {
        let info = self.write(py, Wait::from_blocking(blocking), |sim| Ok(sim.solve_static()?))?;
        info::static_solve(py, &info)
    }

    /// Static solve recording, after every CG iteration, the relative error
    /// `‖u_k − reference‖ / ‖reference‖` and the displacement at `probe`.
    /// Returns `(errors (k+1,), probe_displacements (k+1, 3), info dict)`;
    /// never raises for non-convergence.
    #[allow(clippy::type_complexity)]
    fn solve_static_traced<'py>(&self, py: Python<'py>, reference: PyReadonlyArray2<'_, f64>, probe: Vec<f64>) -> PyResult<(Bound<'py, PyArray1<f64>>, Bound<'py, PyArray2<f64>>, Bound<'py, PyDict>)> {
        let reference = conv::flat3(&reference, "reference")?;
        let probe = vec3(&probe, "probe")?;
        let trace = self.write(py, Wait::Yes, |sim| Ok(sim.solve_static_traced(&reference, probe)?))?;
        let info = info::cg(py, &trace.info.cg, trace.info.converged, trace.info.wall_time)?;
        Ok((PyArray1::from_vec(py, trace.errors), rows_to_array2(py, &trace.probes), info))
    }

    /// Static equilibrium by sparse Cholesky (faer): the reference. Returns wall time (s).
    fn solve_static_direct(&self, py: Python<'_>) -> PyResult<f64> {
        Ok(self.write(py, Wait::Yes, |sim| Ok(sim.solve_static_direct()?))?)
    }

    /// One implicit Euler step of `dt` seconds. Returns a dict (iterations, residual,
    /// converged, wall_time, time, preconditioner_setup, inverted_cells, phases: seconds of
    /// forces, preconditioner_refresh, start, cg). With `tolerance = 0` every step uses
    /// exactly `max_iterations` CG iterations (real-time budget mode). With `strict` a
    /// step that stops at `max_iterations` raises `ConvergenceError` (state kept). Another
    /// thread's step or change runs first; with `blocking=False` this raises `BusyError`
    /// instead of waiting for it.
    #[pyo3(signature = (dt, blocking=true))]
    fn step<'py>(&self, py: Python<'py>, dt: f64, blocking: bool) -> PyResult<Bound<'py, PyDict>> {
        let info = self.write(py, Wait::from_blocking(blocking), |sim| Ok(sim.step(dt)?))?;
        info::step(py, &info)
    }

    /// Bytes held, by part: dict with body, discretization, operators, matrix_free,
    /// preconditioner, linearization, state, total, fine_cells and bytes_per_fine_cell
    /// (the preconditioner is built at the first solve: ask after a step).
    fn memory<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let m = self.read(py, |sim| Ok(sim.memory()))?;
        info::memory(py, &m)
    }

    /// Energies: dict with kinetic, elastic, spring, gravity (J). The first call may wait
    /// for a step in flight; from then on every step evaluates them as it completes.
    fn energies<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let e = match self.shared.view().energies() {
            Some(e) => e,
            None => {
                self.energies.store(true, Ordering::Relaxed);
                // Republish the current state with its energies.
                self.write(py, Wait::Yes, |sim| Ok(sim.energies()))?
            }
        };
        let d = PyDict::new(py);
        d.set_item("kinetic", e[0])?;
        d.set_item("elastic", e[1])?;
        d.set_item("spring", e[2])?;
        d.set_item("gravity", e[3])?;
        Ok(d)
    }

    /// Total mass `Σ fill ρ h³` (kg).
    fn total_mass(&self, py: Python<'_>) -> PyResult<f64> {
        Ok(self.read(py, |sim| Ok(sim.total_mass()))?)
    }

    /// External nodal forces (gravity, point forces, constant spring parts), (n, 3).
    fn external_force<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        Ok(flat_to_array2(py, &self.read(py, |sim| Ok(sim.external_force()))?))
    }

    /// `K u + K_s u − f` per node, (n, 3): the reactions on fixed nodes at equilibrium.
    fn residual_forces<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        Ok(flat_to_array2(py, &self.read(py, |sim| Ok(sim.residual_forces()))?))
    }

    /// Displacement at points (float64 (k, 3) in, (k, 3) out).
    fn probe<'py>(&self, py: Python<'py>, points: PyReadonlyArray2<'_, f64>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let points = conv::rows3(&points, "points")?;
        let d = self.shared.view().probe(&points).map_err(Error::from)?;
        Ok(rows_to_array2(py, &d))
    }

    /// Deformed surface vertex positions, float64 (n, 3).
    fn deformed_surface<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        rows_to_array2(py, self.shared.view().deformed_surface())
    }

    // ---- N_Rend: the surface for a camera (core: geometry::render_level) ----

    /// The surface from the displacement truncated at one octree level (`level = Nmax`:
    /// identical to `deformed_surface`), float64 (n, 3).
    fn surface_at_level<'py>(&self, py: Python<'py>, level: u32) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let view = self.shared.view();
        let s = py.detach(|| guard(|| Ok(view.surface_at_level(level)?)))?;
        Ok(rows_to_array2(py, &s))
    }

    /// The surface for a camera: `(vertices float64 (n, 3), levels uint8 (n,), info dict)`;
    /// see `octoflex.rendering` for the camera and the info keys.
    #[pyo3(signature = (camera, tolerance_px=0.5, hidden_level=1, probe_level=None, backface_cos=0.0, frustum_margin_px=2.0))]
    #[allow(clippy::too_many_arguments, clippy::type_complexity)]
    fn surface_for_camera<'py>(
        &self,
        py: Python<'py>,
        camera: &Bound<'_, PyAny>,
        tolerance_px: f64,
        hidden_level: u32,
        probe_level: Option<u32>,
        backface_cos: f64,
        frustum_margin_px: f64,
    ) -> PyResult<(Bound<'py, PyArray2<f64>>, Bound<'py, PyArray1<u8>>, Bound<'py, PyDict>)> {
        let cam = conv::camera(camera)?;
        let params = core::RenderParams { tolerance_px, hidden_level, probe_level, backface_cos, frustum_margin_px };
        let view = self.shared.view();
        let (out, setup) = py.detach(|| guard(|| Ok(view.surface_for_camera(&cam, &params)?)))?;
        let d = info::camera_surface(py, &out, setup, tolerance_px, view.body().max_level())?;
        Ok((rows_to_array2(py, &out.positions), PyArray1::from_vec(py, out.levels), d))
    }

    /// Scalar triplets `(rows, cols, values)` of `mass·M + stiffness·K + springs·K_s`,
    /// for building a scipy sparse matrix (duplicates must be summed).
    #[pyo3(signature = (mass=0.0, stiffness=1.0, springs=0.0))]
    #[allow(clippy::type_complexity)]
    fn system_triplets<'py>(&self, py: Python<'py>, mass: f64, stiffness: f64, springs: f64) -> PyResult<(Bound<'py, PyArray1<i64>>, Bound<'py, PyArray1<i64>>, Bound<'py, PyArray1<f64>>)> {
        let t = self.read(py, |sim| Ok(sim.system_triplets(mass, stiffness, springs)))?;
        let r: Vec<i64> = t.iter().map(|e| e.0 as i64).collect();
        let c: Vec<i64> = t.iter().map(|e| e.1 as i64).collect();
        let v: Vec<f64> = t.iter().map(|e| e.2).collect();
        Ok((PyArray1::from_vec(py, r), PyArray1::from_vec(py, c), PyArray1::from_vec(py, v)))
    }

    /// Multilevel preconditioner parameters: Chebyshev degree of the pre/post smoother,
    /// lower end of the smoothing interval (fraction of λ_max), the largest DOF count
    /// solved directly at the coarsest level, the V-cycles that solve the first coarse
    /// level's correction (1: a plain V-cycle; 2: a W-cycle at that level; 0, the default:
    /// 2), and (corotational law, `corotated` tangent preconditioner) the strain
    /// `‖Rᵀ F − I‖` above which a fine cell's nodes get one more local smoothing step
    /// (default 0.7; `inf`: none, one more Chebyshev degree on the whole finest level).
    #[pyo3(signature = (smoother_degree=2, smoothing_range=0.1, coarse_max_dofs=1000, first_coarse_cycles=0, local_smoothing_strain=0.7))]
    fn set_multigrid(&self, py: Python<'_>, smoother_degree: usize, smoothing_range: f64, coarse_max_dofs: usize, first_coarse_cycles: usize, local_smoothing_strain: f64) -> PyResult<()> {
        Ok(self.write(py, Wait::Yes, |sim| {
            let p = core::MultigridParams { smoother_degree, smoothing_range, coarse_max_dofs, first_coarse_cycles, local_smoothing_strain, ..sim.multigrid };
            Ok(sim.set_multigrid(p)?)
        })?)
    }

    /// Drops the cached multilevel preconditioner; the next solve rebuilds it (and reports
    /// the time as ``preconditioner_setup``).
    fn invalidate_preconditioner(&self, py: Python<'_>) -> PyResult<()> {
        Ok(self.write(py, Wait::Yes, |sim| {
            sim.invalidate_preconditioner();
            Ok(())
        })?)
    }

    /// Bytes held by the cached multilevel preconditioner (0 before the first solve).
    fn preconditioner_bytes(&self, py: Python<'_>) -> PyResult<usize> {
        Ok(self.read(py, |sim| Ok(sim.preconditioner_bytes()))?)
    }

    /// The preconditioner's bytes by part and level (matrices, smoothers, corotated cells,
    /// work vectors, the coarsest factor): a dict name -> bytes, in the core's order.
    fn preconditioner_parts<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let parts = self.read(py, |sim| Ok(sim.preconditioner_parts()))?;
        let d = PyDict::new(py);
        for (name, b) in parts {
            d.set_item(name, b)?;
        }
        Ok(d)
    }

    /// Bytes held by the assembled operators.
    fn operator_bytes(&self, py: Python<'_>) -> PyResult<usize> {
        Ok(self.read(py, |sim| Ok(sim.operators().bytes()))?)
    }

    /// Whether each surface vertex is held (all its nodes fully fixed), bool (n,).
    fn fixed_surface_vertices<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<bool>>> {
        Ok(PyArray1::from_vec(py, self.read(py, |sim| Ok(sim.fixed_surface_vertices()))?))
    }

    /// DOFs of the multigrid levels after a solve, coarse first.
    fn multigrid_levels(&self, py: Python<'_>) -> PyResult<Vec<usize>> {
        Ok(self.read(py, |sim| Ok(sim.multigrid_levels()))?)
    }

    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        let view = self.shared.view();
        let basis = self.read(py, |sim| Ok(sim.solver.basis.name()))?;
        Ok(format!("Simulation(dofs={}, basis={basis:?}, time={})", view.dofs(), view.time()))
    }
}
