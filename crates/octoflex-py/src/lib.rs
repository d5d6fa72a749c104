//! Thin PyO3 binding of `octoflex-core`: converts arrays and errors, nothing else.
//!
//! Every entry point runs inside [`guard`], so a Rust panic becomes
//! `octoflex.InternalError` instead of aborting or leaking a `PanicException`.

use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArray2};
use octoflex_core as core;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::Arc;

mod adaptive;
mod errors;
mod kernels;
use errors::{internal_error, py_err, CoreError};

/// Runs `f`, turning core errors and panics into Python exceptions.
fn guard<T>(py: Python<'_>, f: impl FnOnce() -> Result<T, CoreError>) -> PyResult<T> {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(Ok(v)) => Ok(v),
        Ok(Err(e)) => Err(py_err(py, e)),
        Err(payload) => {
            let msg = payload
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| payload.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_else(|| "unknown panic".into());
            Err(internal_error(py, &msg))
        }
    }
}

fn rows3(a: &PyReadonlyArray2<'_, f64>, what: &str) -> Result<Vec<[f64; 3]>, CoreError> {
    let v = a.as_array();
    if v.ncols() != 3 {
        return Err(CoreError::Input(format!("{what} must have shape (n, 3), got {:?}", v.shape())));
    }
    Ok(v.rows().into_iter().map(|r| [r[0], r[1], r[2]]).collect())
}

fn vec3(v: &[f64], what: &str) -> Result<[f64; 3], CoreError> {
    if v.len() != 3 {
        return Err(CoreError::Input(format!("{what} must have 3 components, got {}", v.len())));
    }
    Ok([v[0], v[1], v[2]])
}

fn to_array2<'py>(py: Python<'py>, rows: Vec<[f64; 3]>) -> Bound<'py, PyArray2<f64>> {
    let n = rows.len();
    let flat: Vec<f64> = rows.into_iter().flatten().collect();
    Array2::from_shape_vec((n, 3), flat).expect("shape").into_pyarray(py)
}

fn flat_to_array2<'py>(py: Python<'py>, flat: &[f64]) -> Bound<'py, PyArray2<f64>> {
    Array2::from_shape_vec((flat.len() / 3, 3), flat.to_vec()).expect("shape").into_pyarray(py)
}

fn parse_axes(axes: &str) -> Result<[bool; 3], CoreError> {
    let mut out = [false; 3];
    for ch in axes.chars() {
        match ch {
            'x' | 'X' => out[0] = true,
            'y' | 'Y' => out[1] = true,
            'z' | 'Z' => out[2] = true,
            _ => return Err(CoreError::Input(format!("axes must be letters among 'xyz', got {axes:?}: pass the axes to hold as one string, such as \"xyz\" (all three, the default), \"z\" or \"xy\""))),
        }
    }
    if out == [false; 3] {
        return Err(CoreError::Input("axes must name at least one of 'x', 'y', 'z', got an empty string: pass \"xyz\" to hold all three (the default)".into()));
    }
    Ok(out)
}

/// A deformable body: octree of the volume inside a closed surface (or a box).
#[pyclass(module = "octoflex._core", frozen)]
struct Body {
    inner: Arc<core::Body>,
}

#[pymethods]
impl Body {
    /// Builds a body from a closed triangle surface.
    #[staticmethod]
    #[pyo3(signature = (vertices, triangles, max_level=5, root=None, margin=0.05, fill_threshold=0.0, samples_per_cell=None, memory_limit_gib=8.0))]
    #[allow(clippy::too_many_arguments)]
    fn from_mesh(
        py: Python<'_>,
        vertices: &Bound<'_, PyAny>,
        triangles: &Bound<'_, PyAny>,
        max_level: u32,
        root: Option<(Vec<f64>, f64)>,
        margin: f64,
        fill_threshold: f64,
        samples_per_cell: Option<u32>,
        memory_limit_gib: f64,
    ) -> PyResult<Self> {
        // Any array-like (lists, other dtypes) through one checked conversion with clear errors.
        let (vertices, triangles): (PyReadonlyArray2<'_, f64>, PyReadonlyArray2<'_, i64>) =
            py.import("octoflex.io")?.getattr("mesh_arrays")?.call1((vertices, triangles))?.extract()?;
        let verts = guard(py, || rows3(&vertices, "vertices"))?;
        let tv = triangles.as_array();
        if tv.ncols() != 3 {
            return Err(py_err(py, CoreError::Input(format!("triangles must have shape (m, 3), got {:?}", tv.shape()))));
        }
        let tris: Vec<[i64; 3]> = tv.rows().into_iter().map(|r| [r[0], r[1], r[2]]).collect();
        let params = guard(py, || body_params(max_level, root, margin, fill_threshold, samples_per_cell, memory_limit_gib))?;
        let body = py.detach(|| {
            catch_unwind(AssertUnwindSafe(|| -> Result<core::Body, CoreError> {
                let (mesh, report) = core::TriMesh::new(verts, &tris).map_err(|e| CoreError::Body(e.into()))?;
                Ok(core::Body::new(core::FillSource::Mesh(mesh, report), &params)?)
            }))
        });
        let body = guard(py, || body.map_err(|_| CoreError::Internal("panic while building the body".into()))?)?;
        Ok(Self { inner: Arc::new(body) })
    }

    /// Builds a body filling the axis-aligned box `[lo, hi]` (exact fill ratios).
    #[staticmethod]
    #[pyo3(signature = (lo, hi, max_level=3, root=None, margin=0.0, memory_limit_gib=8.0))]
    fn box_(py: Python<'_>, lo: Vec<f64>, hi: Vec<f64>, max_level: u32, root: Option<(Vec<f64>, f64)>, margin: f64, memory_limit_gib: f64) -> PyResult<Self> {
        let body = guard(py, || {
            let params = body_params(max_level, root, margin, 0.0, None, memory_limit_gib)?;
            Ok(core::Body::new(core::FillSource::Box { lo: vec3(&lo, "lo")?, hi: vec3(&hi, "hi")? }, &params)?)
        })?;
        Ok(Self { inner: Arc::new(body) })
    }

    /// Finest level `Nmax`.
    #[getter]
    fn max_level(&self) -> u32 {
        self.inner.max_level()
    }

    /// Root cube as `(origin (3,), size)`.
    #[getter]
    fn root(&self) -> (Vec<f64>, f64) {
        (self.inner.root.origin.to_vec(), self.inner.root.size)
    }

    /// Cell size `h_l = H / 2^l` (m).
    fn cell_size(&self, level: u32) -> f64 {
        self.inner.cell_size(level)
    }

    /// Number of fine nodes (nodal DOFs / 3).
    #[getter]
    fn node_count(&self) -> usize {
        self.inner.node_count()
    }

    /// Number of hierarchical coefficients (3-vectors).
    #[getter]
    fn coefficient_count(&self) -> usize {
        self.inner.hierarchy.n_coefficients
    }

    /// Volume enclosed by the input mesh (divergence theorem) or the box (m³).
    #[getter]
    fn source_volume(&self) -> f64 {
        self.inner.source_volume
    }

    /// Fill-weighted volume `Σ fill h³` at a level (m³).
    fn fill_volume(&self, level: u32) -> PyResult<f64> {
        self.check_level(level)?;
        Ok(self.inner.fill_volume(level))
    }

    /// Active cells of a level as integer lattice coordinates, int64 (n, 3).
    fn cells<'py>(&self, py: Python<'py>, level: u32) -> PyResult<Bound<'py, PyArray2<i64>>> {
        self.check_level(level)?;
        let keys = &self.inner.octree.levels[level as usize].keys;
        let flat: Vec<i64> = keys.iter().flat_map(|&k| core::unpack_key(k).map(|c| c as i64)).collect();
        Ok(Array2::from_shape_vec((keys.len(), 3), flat).expect("shape").into_pyarray(py))
    }

    /// Fill ratio of each active cell of a level, float64 (n,).
    fn fill<'py>(&self, py: Python<'py>, level: u32) -> PyResult<Bound<'py, PyArray1<f64>>> {
        self.check_level(level)?;
        Ok(PyArray1::from_vec(py, self.inner.octree.levels[level as usize].fill.clone()))
    }

    /// Rest positions of the fine nodes, float64 (n, 3).
    fn node_positions<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        to_array2(py, (0..self.inner.node_count()).map(|i| self.inner.node_position(i)).collect())
    }

    /// Node indices of each fine cell, int64 (n, 8), local order `ix + 2 iy + 4 iz`.
    fn cell_nodes<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<i64>> {
        let c = self.inner.cell_nodes();
        let flat: Vec<i64> = c.iter().flat_map(|r| r.map(|x| x as i64)).collect();
        Array2::from_shape_vec((c.len(), 8), flat).expect("shape").into_pyarray(py)
    }

    /// Rest surface vertices, float64 (n, 3).
    #[getter]
    fn surface_vertices<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        to_array2(py, self.inner.surface.vertices.clone())
    }

    /// Surface triangles, int64 (m, 3).
    #[getter]
    fn surface_triangles<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<i64>> {
        let t = &self.inner.surface.triangles;
        let flat: Vec<i64> = t.iter().flat_map(|r| r.map(|x| x as i64)).collect();
        Array2::from_shape_vec((t.len(), 3), flat).expect("shape").into_pyarray(py)
    }

    /// Per-level statistics: list of dicts with `level, cell_size, active_cells,
    /// full_cells, vertices, new_vertices (hierarchical coefficients), fill_volume`.
    fn level_stats<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyDict>>> {
        let b = &self.inner;
        let mut out = Vec::new();
        for l in 0..=b.max_level() {
            let d = PyDict::new(py);
            let cells = &b.octree.levels[l as usize];
            let lv = &b.hierarchy.levels[l as usize];
            d.set_item("level", l)?;
            d.set_item("cell_size", b.cell_size(l))?;
            d.set_item("active_cells", cells.keys.len())?;
            d.set_item("full_cells", cells.fill.iter().filter(|&&f| f >= 1.0 - 1e-12).count())?;
            d.set_item("vertices", lv.keys.len())?;
            d.set_item("new_vertices", lv.new_vertices.len())?;
            d.set_item("fill_volume", b.fill_volume(l))?;
            out.push(d);
        }
        Ok(out)
    }

    /// Mesh validation report (None for boxes): welded, dropped, flipped, volume, area.
    fn mesh_report<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        let Some(r) = &self.inner.mesh_report else { return Ok(None) };
        let d = PyDict::new(py);
        d.set_item("welded_vertices", r.welded_vertices)?;
        d.set_item("dropped_degenerate", r.dropped_degenerate)?;
        d.set_item("unreferenced_vertices", r.unreferenced_vertices)?;
        d.set_item("flipped", r.flipped)?;
        d.set_item("enclosed_volume", r.enclosed_volume)?;
        d.set_item("area", r.area)?;
        Ok(Some(d))
    }

    /// Bytes held by the octree, hierarchy and embedding.
    fn memory_bytes(&self) -> usize {
        let b = &self.inner;
        let oct: usize = b.octree.levels.iter().map(|l| l.keys.len() * 16).sum();
        let hie: usize = b.hierarchy.levels.iter().map(|l| l.keys.len() * 16 + l.cell_corners.len() * 32 + l.parent_idx.len() * 12 + l.parent_ptr.len() * 4 + l.new_vertices.len() * 4).sum();
        let emb = b.embedding.points.len() * std::mem::size_of::<core::EmbeddedPoint>();
        oct + hie + emb
    }

    fn __repr__(&self) -> String {
        format!(
            "Body(max_level={}, fine_cells={}, nodes={}, coefficients={})",
            self.inner.max_level(),
            self.inner.octree.fine_cells(),
            self.inner.node_count(),
            self.inner.hierarchy.n_coefficients
        )
    }
}

impl Body {
    fn check_level(&self, level: u32) -> PyResult<()> {
        if level > self.inner.max_level() {
            return Err(Python::attach(|py| py_err(py, CoreError::Input(format!("level {level} is out of range: this body has levels 0..={}", self.inner.max_level())))));
        }
        Ok(())
    }
}

fn body_params(max_level: u32, root: Option<(Vec<f64>, f64)>, margin: f64, fill_threshold: f64, samples: Option<u32>, limit_gib: f64) -> Result<core::BodyParams, CoreError> {
    let root = match root {
        Some((o, s)) => Some(core::RootCube { origin: vec3(&o, "root origin")?, size: s }),
        None => None,
    };
    if !(margin.is_finite() && margin >= 0.0) {
        return Err(CoreError::Input(format!("margin must be finite and >= 0 (a relative enlargement of the root cube), got {margin}; 0.05 is the default")));
    }
    if !(limit_gib.is_finite() && limit_gib > 0.0) {
        return Err(CoreError::Input(format!("memory_limit_gib must be > 0, got {limit_gib}")));
    }
    if samples == Some(0) {
        return Err(CoreError::Input("samples_per_cell must be >= 1".into()));
    }
    Ok(core::BodyParams {
        max_level,
        root,
        margin,
        fill_threshold,
        samples_per_cell: samples,
        memory_limit: (limit_gib * (1u64 << 30) as f64) as u64,
    })
}

/// Isotropic linear-elastic material (SI units).
#[pyclass(module = "octoflex._core", frozen)]
#[derive(Clone)]
struct Material {
    inner: core::Material,
}

#[pymethods]
impl Material {
    #[new]
    #[pyo3(signature = (young=1e5, poisson=0.3, density=1000.0, rayleigh_stiffness=0.0, rayleigh_mass=0.0))]
    fn new(py: Python<'_>, young: f64, poisson: f64, density: f64, rayleigh_stiffness: f64, rayleigh_mass: f64) -> PyResult<Self> {
        let inner = core::Material { young, poisson, density, rayleigh_stiffness, rayleigh_mass };
        guard(py, || Ok(inner.validate()?))?;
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

/// A body, a material, constraints, loads and the state (u, v, t).
#[pyclass(module = "octoflex._core")]
struct Simulation {
    inner: core::Simulation,
}

fn cg_dict<'py>(py: Python<'py>, cg: &core::CgInfo, wall: f64) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("iterations", cg.iterations)?;
    d.set_item("residual", cg.relative_residual)?;
    d.set_item("converged", cg.converged)?;
    d.set_item("wall_time", wall)?;
    d.set_item("residual_history", cg.residual_history.clone())?;
    Ok(d)
}

fn static_dict<'py>(py: Python<'py>, info: &core::StaticInfo) -> PyResult<Bound<'py, PyDict>> {
    let d = cg_dict(py, &info.cg, info.wall_time)?;
    d.set_item("preconditioner_setup", info.preconditioner_setup)?;
    d.set_item("newton_iterations", info.newton_iterations)?;
    d.set_item("newton_residuals", info.newton_residuals.clone())?;
    d.set_item("inverted_cells", info.inverted_cells)?;
    Ok(d)
}

#[pymethods]
impl Simulation {
    #[new]
    #[pyo3(signature = (body, material, basis="multigrid", tolerance=1e-8, max_iterations=1000, gravity=None, law="corotational"))]
    #[allow(clippy::too_many_arguments)]
    fn new(py: Python<'_>, body: &Body, material: &Material, basis: &str, tolerance: f64, max_iterations: usize, gravity: Option<Vec<f64>>, law: &str) -> PyResult<Self> {
        let b = body.inner.clone();
        let m = material.inner;
        let mut inner = guard(py, || Ok(py.detach(|| core::Simulation::new(b, m))?))?;
        guard(py, || {
            inner.set_solver(core::SolverParams { basis: parse_basis(basis)?, tolerance, max_iterations, ..Default::default() })?;
            if let Some(g) = gravity {
                inner.set_gravity(vec3(&g, "gravity")?)?;
            }
            inner.set_law(parse_law(law)?);
            Ok(())
        })?;
        Ok(Self { inner })
    }

    /// The full state (body, material, constraints, loads, springs, solver, displacement,
    /// velocity, warm start, time) as bytes; ``Simulation.from_bytes`` restores it so that
    /// continuing gives bit-for-bit the same trajectory. ``octoflex.save_state`` writes it
    /// to a file.
    fn to_bytes<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, pyo3::types::PyBytes>> {
        let b = guard(py, || Ok(self.inner.to_bytes()))?;
        Ok(pyo3::types::PyBytes::new(py, &b))
    }

    /// Restores a simulation saved by ``to_bytes``; truncated or corrupted data raises
    /// ``StateFileError``.
    #[staticmethod]
    fn from_bytes(py: Python<'_>, data: &[u8]) -> PyResult<Self> {
        let inner = guard(py, || Ok(py.detach(|| core::Simulation::from_bytes(data))?))?;
        Ok(Self { inner })
    }

    /// The body.
    #[getter]
    fn body(&self) -> Body {
        Body { inner: self.inner.body().clone() }
    }

    /// The material; assigning one re-assembles the operators.
    #[getter]
    fn material(&self) -> Material {
        Material { inner: *self.inner.material() }
    }
    #[setter]
    fn set_material(&mut self, py: Python<'_>, m: &Material) -> PyResult<()> {
        guard(py, || Ok(self.inner.set_material(m.inner)?))
    }

    /// Constitutive law: "linear", "corotational" or "neo_hookean".
    #[getter]
    fn law(&self) -> &'static str {
        self.inner.law().name()
    }
    #[setter]
    fn set_law(&mut self, py: Python<'_>, law: &str) -> PyResult<()> {
        guard(py, || {
            self.inner.set_law(parse_law(law)?);
            Ok(())
        })
    }

    /// How BPX / multigrid follow a nonlinear law's tangent: "corotated" (default: the
    /// linear hierarchy follows the rotations, its coarse operators re-rotated cell by cell
    /// at every step) or "rebuild" (the reference: rebuilt from the assembled tangent at
    /// every linearisation).
    #[getter]
    fn tangent_preconditioner(&self) -> &'static str {
        self.inner.tangent_preconditioner().name()
    }
    #[setter]
    fn set_tangent_preconditioner(&mut self, py: Python<'_>, mode: &str) -> PyResult<()> {
        guard(py, || {
            let m = core::TangentPreconditioner::parse(mode)
                .ok_or_else(|| CoreError::Input(format!("unknown tangent_preconditioner {mode:?}: use one of {:?}", core::TangentPreconditioner::NAMES)))?;
            self.inner.set_tangent_preconditioner(m);
            Ok(())
        })
    }

    /// Newton settings of nonlinear static solves: relative residual target, iteration
    /// limit, backtracking line search.
    #[pyo3(signature = (tolerance=1e-6, max_iterations=100, line_search=true))]
    fn set_newton(&mut self, py: Python<'_>, tolerance: f64, max_iterations: usize, line_search: bool) -> PyResult<()> {
        guard(py, || Ok(self.inner.set_newton_params(core::NewtonParams { tolerance, max_iterations, line_search })?))
    }

    /// Elastic nodal forces of the current law at the current displacement, (n, 3).
    fn elastic_force<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        flat_to_array2(py, &self.inner.elastic_force())
    }

    /// Cells with `det F <= 0` at the current displacement.
    fn inverted_cells(&self) -> usize {
        self.inner.inverted_cells()
    }

    /// Basis / preconditioner name: "nodal", "jacobi" or "hierarchical".
    #[getter]
    fn basis(&self) -> &'static str {
        self.inner.solver.basis.name()
    }
    #[setter]
    fn set_basis(&mut self, py: Python<'_>, basis: &str) -> PyResult<()> {
        guard(py, || {
            self.inner.solver.basis = parse_basis(basis)?;
            Ok(())
        })
    }
    #[getter]
    fn tolerance(&self) -> f64 {
        self.inner.solver.tolerance
    }
    #[setter]
    fn set_tolerance(&mut self, py: Python<'_>, t: f64) -> PyResult<()> {
        let mut p = self.inner.solver;
        p.tolerance = t;
        guard(py, || Ok(self.inner.set_solver(p)?))
    }
    #[getter]
    fn max_iterations(&self) -> usize {
        self.inner.solver.max_iterations
    }
    #[setter]
    fn set_max_iterations(&mut self, py: Python<'_>, n: usize) -> PyResult<()> {
        let mut p = self.inner.solver;
        p.max_iterations = n;
        guard(py, || Ok(self.inner.set_solver(p)?))
    }
    /// Dynamic steps: CG starts from the energy-optimal combination of the last this many
    /// steps' velocity changes (0: from the last one as is; default 2, at most 8).
    #[getter]
    fn warm_start_history(&self) -> usize {
        self.inner.solver.warm_start_history
    }
    #[setter]
    fn set_warm_start_history(&mut self, py: Python<'_>, k: usize) -> PyResult<()> {
        let mut p = self.inner.solver;
        p.warm_start_history = k;
        guard(py, || Ok(self.inner.set_solver(p)?))
    }

    /// Gravity acceleration (m/s²), (3,).
    #[getter]
    fn gravity(&self) -> Vec<f64> {
        self.inner.gravity().to_vec()
    }
    #[setter]
    fn set_gravity(&mut self, py: Python<'_>, g: Vec<f64>) -> PyResult<()> {
        guard(py, || Ok(self.inner.set_gravity(vec3(&g, "gravity")?)?))
    }

    /// Number of nodal DOFs (3 × nodes).
    #[getter]
    fn dofs(&self) -> usize {
        self.inner.dofs()
    }

    /// Simulated time (s).
    #[getter]
    fn time(&self) -> f64 {
        self.inner.time()
    }

    /// Nodal displacements, float64 (n, 3) (a copy).
    #[getter]
    fn displacement<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        flat_to_array2(py, self.inner.displacement())
    }

    /// Nodal velocities, float64 (n, 3) (a copy).
    #[getter]
    fn velocity<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        flat_to_array2(py, self.inner.velocity())
    }

    /// Sets displacement and velocity (both float64 (n, 3)) and time.
    #[pyo3(signature = (displacement, velocity, time=0.0))]
    fn set_state(&mut self, py: Python<'_>, displacement: PyReadonlyArray2<'_, f64>, velocity: PyReadonlyArray2<'_, f64>, time: f64) -> PyResult<()> {
        guard(py, || {
            let u: Vec<f64> = rows3(&displacement, "displacement")?.into_iter().flatten().collect();
            let v: Vec<f64> = rows3(&velocity, "velocity")?.into_iter().flatten().collect();
            if u.len() != self.inner.dofs() || v.len() != self.inner.dofs() {
                return Err(CoreError::Input(format!("displacement and velocity must have shape ({}, 3), one row per node: pass arrays shaped like sim.displacement", self.inner.dofs() / 3)));
            }
            Ok(self.inner.set_state(&u, &v, time)?)
        })
    }

    /// The last velocity change, float64 (n, 3): the next step's CG initial guess (with
    /// `warm_start_history` > 0, the latest vector its start combines).
    #[getter]
    fn warm_start<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        flat_to_array2(py, self.inner.warm_start())
    }

    /// Sets the next step's CG initial guess, float64 (n, 3) (``set_state`` zeroes it; with
    /// `warm_start_history` > 0 it replaces the history: the step starts from its
    /// energy-optimal multiple).
    fn set_warm_start(&mut self, py: Python<'_>, values: PyReadonlyArray2<'_, f64>) -> PyResult<()> {
        guard(py, || {
            let w: Vec<f64> = rows3(&values, "values")?.into_iter().flatten().collect();
            Ok(self.inner.set_warm_start(&w)?)
        })
    }

    /// Zero displacement and velocity, time 0 (constraints and loads are kept).
    fn reset(&mut self) {
        self.inner.reset()
    }

    /// Fixes every node whose rest position is in the closed box `[lo, hi]`.
    /// `axes` is a subset of "xyz". Returns the number of nodes fixed; an empty selection
    /// raises `InputError` (pass `allow_empty=True` to accept it).
    #[pyo3(signature = (lo, hi, axes="xyz", displacement=None, allow_empty=false))]
    fn fix_box(&mut self, py: Python<'_>, lo: Vec<f64>, hi: Vec<f64>, axes: &str, displacement: Option<Vec<f64>>, allow_empty: bool) -> PyResult<usize> {
        guard(py, || {
            let (lo, hi) = (vec3(&lo, "lo")?, vec3(&hi, "hi")?);
            let nodes = self.inner.nodes_in_box(lo, hi);
            if nodes.is_empty() && !allow_empty {
                return Err(CoreError::Input(format!("the fixed box [{lo:?}, {hi:?}] contains no node of the body: enlarge it (node spacing is {:.4e} m)", self.inner.body().cell_size(self.inner.body().max_level()))));
            }
            let value = match displacement {
                Some(d) => vec3(&d, "displacement")?,
                None => [0.0; 3],
            };
            self.inner.fix_nodes(&nodes, parse_axes(axes)?, value)?;
            Ok(nodes.len())
        })
    }

    /// Fixes nodes by index (int array (k,)).
    #[pyo3(signature = (nodes, axes="xyz", displacement=None))]
    fn fix_nodes(&mut self, py: Python<'_>, nodes: PyReadonlyArray1<'_, i64>, axes: &str, displacement: Option<Vec<f64>>) -> PyResult<()> {
        let idx: Vec<i64> = nodes.as_array().to_vec();
        guard(py, || {
            let mut v = Vec::with_capacity(idx.len());
            for i in idx {
                if i < 0 {
                    return Err(CoreError::Input(format!("node index {i} is negative: node indices are 0-based rows of body.node_positions()")));
                }
                v.push(i as usize);
            }
            let value = match displacement {
                Some(d) => vec3(&d, "displacement")?,
                None => [0.0; 3],
            };
            Ok(self.inner.fix_nodes(&v, parse_axes(axes)?, value)?)
        })
    }

    /// Fixes the nodes of the cells holding the given surface vertices (int array (k,)).
    /// Returns the number of nodes fixed.
    #[pyo3(signature = (vertices, axes="xyz"))]
    fn fix_surface_vertices(&mut self, py: Python<'_>, vertices: PyReadonlyArray1<'_, i64>, axes: &str) -> PyResult<usize> {
        let idx: Vec<i64> = vertices.as_array().to_vec();
        guard(py, || {
            let v: Vec<usize> = idx.iter().map(|&i| i.max(0) as usize).collect();
            if idx.iter().any(|&i| i < 0) {
                return Err(CoreError::Input("surface vertex indices must be >= 0: they are 0-based rows of body.surface_vertices".into()));
            }
            let nodes = self.inner.nodes_of_surface_vertices(&v)?;
            self.inner.fix_nodes(&nodes, parse_axes(axes)?, [0.0; 3])?;
            Ok(nodes.len())
        })
    }

    /// Releases all fixed nodes.
    fn clear_constraints(&mut self) {
        self.inner.clear_constraints()
    }

    /// Boolean mask of fixed DOFs, (n, 3).
    fn fixed_mask<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<bool>> {
        let f = &self.inner.constraints().fixed;
        Array2::from_shape_vec((f.len() / 3, 3), f.clone()).expect("shape").into_pyarray(py)
    }

    /// Adds a constant force (N) at a point of the body (trilinear weights of its cell).
    fn add_force(&mut self, py: Python<'_>, point: Vec<f64>, force: Vec<f64>) -> PyResult<()> {
        guard(py, || Ok(self.inner.add_force(vec3(&point, "point")?, vec3(&force, "force")?)?))
    }

    /// Adds a constant force (N) at a surface vertex.
    fn add_surface_force(&mut self, py: Python<'_>, vertex: usize, force: Vec<f64>) -> PyResult<()> {
        guard(py, || Ok(self.inner.add_surface_force(vertex, vec3(&force, "force")?)?))
    }

    /// Removes all point forces.
    fn clear_forces(&mut self) {
        self.inner.clear_forces()
    }

    /// Adds a spring (N/m) from a material point to a target; returns its id.
    fn add_spring(&mut self, py: Python<'_>, point: Vec<f64>, target: Vec<f64>, stiffness: f64) -> PyResult<usize> {
        guard(py, || Ok(self.inner.add_spring(vec3(&point, "point")?, vec3(&target, "target")?, stiffness)?))
    }

    /// Adds a spring from a surface vertex to a target; returns its id.
    fn add_surface_spring(&mut self, py: Python<'_>, vertex: usize, target: Vec<f64>, stiffness: f64) -> PyResult<usize> {
        guard(py, || Ok(self.inner.add_surface_spring(vertex, vec3(&target, "target")?, stiffness)?))
    }

    /// Moves a spring's target.
    fn set_spring_target(&mut self, py: Python<'_>, spring: usize, target: Vec<f64>) -> PyResult<()> {
        guard(py, || Ok(self.inner.set_spring_target(spring, vec3(&target, "target")?)?))
    }

    /// Removes a spring.
    fn remove_spring(&mut self, py: Python<'_>, spring: usize) -> PyResult<()> {
        guard(py, || Ok(self.inner.remove_spring(spring)?))
    }

    /// Current position of a spring's anchor point, (3,).
    fn spring_anchor(&self, py: Python<'_>, spring: usize) -> PyResult<Vec<f64>> {
        guard(py, || Ok(self.inner.spring_anchor(spring)?.to_vec()))
    }

    /// Static equilibrium `K u = f` by CG (warm start from the current displacement).
    /// Returns a dict (iterations, residual, converged, wall_time, residual_history);
    /// raises `ConvergenceError` when the tolerance is not reached.
    fn solve_static<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let info = guard(py, || Ok(py.detach(|| self.inner.solve_static())?))?;
        static_dict(py, &info)
    }

    /// Static solve recording, after every CG iteration, the relative error
    /// `‖u_k − reference‖ / ‖reference‖` and the displacement at `probe`.
    /// Returns `(errors (k+1,), probe_displacements (k+1, 3), info dict)`;
    /// never raises for non-convergence.
    #[allow(clippy::type_complexity)]
    fn solve_static_traced<'py>(&mut self, py: Python<'py>, reference: PyReadonlyArray2<'_, f64>, probe: Vec<f64>) -> PyResult<(Bound<'py, PyArray1<f64>>, Bound<'py, PyArray2<f64>>, Bound<'py, PyDict>)> {
        let refv: Vec<f64> = guard(py, || Ok(rows3(&reference, "reference")?.into_iter().flatten().collect()))?;
        let p = guard(py, || vec3(&probe, "probe"))?;
        let (errs, tips, info) = guard(py, || {
            if refv.len() != self.inner.dofs() {
                return Err(CoreError::Input(format!("reference must have shape ({}, 3)", self.inner.dofs() / 3)));
            }
            let e = core::embed_point(self.inner.body(), p);
            let nodes = self.inner.body().cell_nodes()[e.cell as usize];
            let norm = refv.iter().map(|x| x * x).sum::<f64>().sqrt().max(f64::MIN_POSITIVE);
            let mut errs = Vec::new();
            let mut tips = Vec::new();
            let mut mon = |_k: usize, x: &[f64]| {
                let d: f64 = x.iter().zip(&refv).map(|(a, b)| (a - b) * (a - b)).sum::<f64>().sqrt();
                errs.push(d / norm);
                let mut t = [0.0; 3];
                for a in 0..8 {
                    for c in 0..3 {
                        t[c] += e.weights[a] * x[3 * nodes[a] as usize + c];
                    }
                }
                tips.push(t);
            };
            let r = self.inner.solve_static_monitored(Some(&mut mon));
            let info = match r {
                Ok(i) => i.cg,
                Err(core::SimulationError::NoConvergence { residual, iterations, .. }) => core::CgInfo { iterations, relative_residual: residual, converged: false, residual_history: vec![] },
                Err(e) => return Err(e.into()),
            };
            Ok((errs, tips, info))
        })?;
        Ok((PyArray1::from_vec(py, errs), to_array2(py, tips), cg_dict(py, &info, 0.0)?))
    }

    /// Static equilibrium by sparse Cholesky (faer): the reference. Returns wall time (s).
    fn solve_static_direct(&mut self, py: Python<'_>) -> PyResult<f64> {
        guard(py, || Ok(py.detach(|| self.inner.solve_static_direct())?))
    }

    /// One implicit Euler step of `dt` seconds. Returns a dict (iterations, residual,
    /// converged, wall_time, time, preconditioner_setup, inverted_cells, phases: seconds of
    /// forces, preconditioner_refresh, start, cg). With `tolerance = 0` every step uses
    /// exactly `max_iterations` CG iterations (real-time budget mode).
    fn step<'py>(&mut self, py: Python<'py>, dt: f64) -> PyResult<Bound<'py, PyDict>> {
        let info = guard(py, || Ok(py.detach(|| self.inner.step(dt))?))?;
        let d = PyDict::new(py);
        d.set_item("iterations", info.iterations)?;
        d.set_item("residual", info.relative_residual)?;
        d.set_item("converged", info.converged)?;
        d.set_item("wall_time", info.wall_time)?;
        d.set_item("time", info.time)?;
        d.set_item("preconditioner_setup", info.preconditioner_setup)?;
        d.set_item("inverted_cells", info.inverted_cells)?;
        let p = PyDict::new(py);
        p.set_item("forces", info.phases.forces)?;
        p.set_item("preconditioner_refresh", info.phases.preconditioner_refresh)?;
        p.set_item("start", info.phases.start)?;
        p.set_item("cg", info.phases.cg)?;
        d.set_item("phases", p)?;
        Ok(d)
    }

    /// Energies: dict with kinetic, elastic, spring, gravity (J).
    fn energies<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let e = self.inner.energies();
        let d = PyDict::new(py);
        d.set_item("kinetic", e[0])?;
        d.set_item("elastic", e[1])?;
        d.set_item("spring", e[2])?;
        d.set_item("gravity", e[3])?;
        Ok(d)
    }

    /// Total mass `Σ fill ρ h³` (kg).
    fn total_mass(&self) -> f64 {
        self.inner.total_mass()
    }

    /// External nodal forces (gravity, point forces, constant spring parts), (n, 3).
    fn external_force<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        flat_to_array2(py, &self.inner.external_force())
    }

    /// `K u + K_s u − f` per node, (n, 3): the reactions on fixed nodes at equilibrium.
    fn residual_forces<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        flat_to_array2(py, &self.inner.residual_forces())
    }

    /// Displacement at points (float64 (k, 3) in, (k, 3) out).
    fn probe<'py>(&self, py: Python<'py>, points: PyReadonlyArray2<'_, f64>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let r = guard(py, || Ok(self.inner.probe(&rows3(&points, "points")?)?))?;
        Ok(to_array2(py, r))
    }

    /// Deformed surface vertex positions, float64 (n, 3).
    fn deformed_surface<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        to_array2(py, self.inner.deformed_surface())
    }

    // ---- N_Rend: the surface for a camera (core: geometry::render_level) ----

    /// The surface from the displacement truncated at one octree level (`level = Nmax`:
    /// identical to `deformed_surface`), float64 (n, 3).
    fn surface_at_level<'py>(&self, py: Python<'py>, level: u32) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let body = self.inner.body().clone();
        let levels = surface_levels(py, &body);
        let u = self.inner.displacement();
        let r = guard(py, || levels.surface_at_level(&body, u, level).map_err(render_err))?;
        Ok(to_array2(py, r))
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
        #[allow(clippy::type_complexity)]
        let (position, forward, up, fov, height, width): (Vec<f64>, Vec<f64>, Vec<f64>, f64, f64, f64) =
            py.import("octoflex.rendering")?.getattr("camera_arguments")?.call1((camera,))?.extract()?;
        let cam = guard(py, || {
            Ok(core::Camera {
                position: vec3(&position, "camera position")?,
                forward: vec3(&forward, "camera forward")?,
                up: vec3(&up, "camera up")?,
                fov_y_degrees: fov,
                height_px: height,
                width_px: width,
            })
        })?;
        let params = core::RenderParams { tolerance_px, hidden_level, probe_level, backface_cos, frustum_margin_px };
        let body = self.inner.body().clone();
        let t0 = std::time::Instant::now();
        let levels = surface_levels(py, &body);
        let setup = t0.elapsed().as_secs_f64();
        let u = self.inner.displacement();
        let out = guard(py, || {
            py.detach(|| catch_unwind(AssertUnwindSafe(|| levels.surface_for_camera(&body, u, &cam, &params))))
                .map_err(|_| CoreError::Internal("panic in surface_for_camera".into()))?
                .map_err(render_err)
        })?;
        let s = &out.stats;
        let d = PyDict::new(py);
        d.set_item("vertices", s.vertices)?;
        d.set_item("visible", PyArray1::from_vec(py, out.visible.clone()))?;
        d.set_item("visible_count", s.visible)?;
        d.set_item("bound", PyArray1::from_vec(py, out.bound.clone()))?;
        d.set_item("at_full_level", s.at_full_level)?;
        d.set_item("per_level", s.per_level.clone())?;
        d.set_item("coefficient_reads", s.coefficient_reads)?;
        d.set_item("coefficient_reads_full", s.coefficient_reads_full)?;
        d.set_item("work_saved", s.work_saved())?;
        d.set_item("visibility_reads", s.visibility_reads)?;
        d.set_item("work_saved_with_visibility", s.work_saved_with_visibility())?;
        d.set_item("values_read", s.values_read)?;
        d.set_item("values_read_full", s.values_read_full)?;
        d.set_item("pyramid_values", s.pyramid_values)?;
        d.set_item("detail_values", s.detail_values)?;
        d.set_item("exact_facing_evaluations", s.exact_facing_evaluations)?;
        d.set_item("reused_positions", s.reused_positions)?;
        d.set_item("pyramid_seconds", s.pyramid_seconds)?;
        d.set_item("visibility_seconds", s.visibility_seconds)?;
        d.set_item("evaluation_seconds", s.evaluation_seconds)?;
        d.set_item("total_seconds", s.total_seconds)?;
        d.set_item("setup_seconds", setup)?;
        d.set_item("tolerance_px", tolerance_px)?;
        d.set_item("max_level", body.max_level())?;
        let lv = PyArray1::from_vec(py, out.levels);
        Ok((to_array2(py, out.positions), lv, d))
    }

    /// Scalar triplets `(rows, cols, values)` of `mass·M + stiffness·K + springs·K_s`,
    /// for building a scipy sparse matrix (duplicates must be summed).
    #[pyo3(signature = (mass=0.0, stiffness=1.0, springs=0.0))]
    #[allow(clippy::type_complexity)]
    fn system_triplets<'py>(&self, py: Python<'py>, mass: f64, stiffness: f64, springs: f64) -> (Bound<'py, PyArray1<i64>>, Bound<'py, PyArray1<i64>>, Bound<'py, PyArray1<f64>>) {
        let t = self.inner.system_triplets(mass, stiffness, springs);
        let r: Vec<i64> = t.iter().map(|e| e.0 as i64).collect();
        let c: Vec<i64> = t.iter().map(|e| e.1 as i64).collect();
        let v: Vec<f64> = t.iter().map(|e| e.2).collect();
        (PyArray1::from_vec(py, r), PyArray1::from_vec(py, c), PyArray1::from_vec(py, v))
    }

    /// Multilevel preconditioner parameters: Chebyshev degree of the pre/post smoother,
    /// lower end of the smoothing interval (fraction of λ_max), the largest DOF count
    /// solved directly at the coarsest level, the V-cycles that solve the first coarse
    /// level's correction (1: a plain V-cycle; 2: a W-cycle at that level; 0, the default:
    /// 2), and (corotational law, `corotated` tangent preconditioner) the strain
    /// `‖Rᵀ F − I‖` above which a fine cell's nodes get one more local smoothing step
    /// (default 0.7; `inf`: none, one more Chebyshev degree on the whole finest level).
    #[pyo3(signature = (smoother_degree=2, smoothing_range=0.1, coarse_max_dofs=1000, first_coarse_cycles=0, local_smoothing_strain=0.7))]
    fn set_multigrid(&mut self, py: Python<'_>, smoother_degree: usize, smoothing_range: f64, coarse_max_dofs: usize, first_coarse_cycles: usize, local_smoothing_strain: f64) -> PyResult<()> {
        guard(py, || {
            if smoother_degree == 0 || !(smoothing_range > 0.0 && smoothing_range < 1.0) {
                return Err(CoreError::Input(format!("smoother_degree must be >= 1 and 0 < smoothing_range < 1 (got {smoother_degree}, {smoothing_range})")));
            }
            if first_coarse_cycles > 2 {
                return Err(CoreError::Input(format!("first_coarse_cycles must be 1 (V-cycle), 2 (W-cycle on the first coarse level) or 0 (the default, 2), got {first_coarse_cycles}")));
            }
            if !(local_smoothing_strain >= 0.0) {
                return Err(CoreError::Input(format!("local_smoothing_strain must be >= 0 (a strain such as 0.7, the default; inf for none), got {local_smoothing_strain}")));
            }
            self.inner.multigrid = core::MultigridParams { smoother_degree, smoothing_range, coarse_max_dofs, first_coarse_cycles, local_smoothing_strain, ..self.inner.multigrid };
            self.inner.invalidate_preconditioner();
            Ok(())
        })
    }

    /// Drops the cached multilevel preconditioner; the next solve rebuilds it (and reports
    /// the time as ``preconditioner_setup``).
    fn invalidate_preconditioner(&mut self) {
        self.inner.invalidate_preconditioner();
    }

    /// Bytes held by the cached multilevel preconditioner (0 before the first solve).
    fn preconditioner_bytes(&self) -> usize {
        self.inner.preconditioner_bytes()
    }

    /// Bytes held by the assembled operators.
    fn operator_bytes(&self) -> usize {
        self.inner.operators().bytes()
    }

    fn __repr__(&self) -> String {
        format!("Simulation(dofs={}, basis={:?}, time={})", self.inner.dofs(), self.inner.solver.basis.name(), self.inner.time())
    }
}

fn parse_law(s: &str) -> Result<core::Law, CoreError> {
    core::Law::parse(s).ok_or_else(|| CoreError::Input(format!("unknown law {s:?}: use one of {:?}", core::Law::NAMES)))
}

fn parse_basis(s: &str) -> Result<core::Basis, CoreError> {
    core::Basis::parse(s).ok_or_else(|| CoreError::Input(format!("unknown basis {s:?}: use one of {:?}", core::Basis::NAMES)))
}

/// Dense hierarchical `(K_h, M_h)` by the paper's Algorithm 1 (small bodies only).
#[pyfunction]
#[pyo3(signature = (body, material, max_coefficients=2000))]
fn algorithm1_matrices<'py>(py: Python<'py>, body: &Body, material: &Material, max_coefficients: usize) -> PyResult<(Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>)> {
    let r = core::algorithm1::hierarchical_matrices(&body.inner, &material.inner, max_coefficients);
    let Some((k, m)) = r else {
        return Err(py_err(py, CoreError::Input(format!("Algorithm 1 is a dense reference for small bodies: this one has {} coefficients (> max_coefficients={max_coefficients})", body.inner.hierarchy.n_coefficients))));
    };
    let n = k.nrows();
    let to = |x: &numpy::ndarray::Array2<f64>| x.clone();
    let ka = Array2::from_shape_fn((n, n), |(i, j)| k[(i, j)]);
    let ma = Array2::from_shape_fn((n, n), |(i, j)| m[(i, j)]);
    Ok((to(&ka).into_pyarray(py), to(&ma).into_pyarray(py)))
}

/// Applies the hierarchical map: fine nodal values `S d` from coefficients `d` (c, 3).
#[pyfunction]
fn hierarchical_to_nodal<'py>(py: Python<'py>, body: &Body, coefficients: PyReadonlyArray2<'_, f64>) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let h = &body.inner.hierarchy;
    let c: Vec<f64> = guard(py, || Ok(rows3(&coefficients, "coefficients")?.into_iter().flatten().collect()))?;
    if c.len() != 3 * h.n_coefficients {
        return Err(py_err(py, CoreError::Input(format!("coefficients must have shape ({}, 3)", h.n_coefficients))));
    }
    let mut out = vec![0.0; 3 * body.inner.node_count()];
    h.apply_s(&c, &mut out, &mut h.scratch());
    Ok(flat_to_array2(py, &out))
}

/// Applies the transpose `Sᵀ g` to fine nodal values `g` (n, 3).
#[pyfunction]
fn nodal_to_hierarchical<'py>(py: Python<'py>, body: &Body, values: PyReadonlyArray2<'_, f64>) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let h = &body.inner.hierarchy;
    let g: Vec<f64> = guard(py, || Ok(rows3(&values, "values")?.into_iter().flatten().collect()))?;
    if g.len() != 3 * body.inner.node_count() {
        return Err(py_err(py, CoreError::Input(format!("values must have shape ({}, 3)", body.inner.node_count()))));
    }
    let mut out = vec![0.0; 3 * h.n_coefficients];
    h.apply_st(&g, &mut out, &mut h.scratch());
    Ok(flat_to_array2(py, &out))
}

// ---- N_Rend support: per-body precomputation, cached while the body lives ----

/// The [`core::SurfaceLevels`] of a body, built once per body (a small cache of weak
/// references, so a dropped body frees its entry).
fn surface_levels(py: Python<'_>, body: &Arc<core::Body>) -> Arc<core::SurfaceLevels> {
    use std::sync::{Mutex, Weak};
    type Entry = (Weak<core::Body>, Arc<core::SurfaceLevels>);
    static CACHE: Mutex<Vec<Entry>> = Mutex::new(Vec::new());
    {
        let mut c = CACHE.lock().unwrap_or_else(|e| e.into_inner());
        c.retain(|e| e.0.strong_count() > 0);
        if let Some(e) = c.iter().find(|e| std::ptr::eq(e.0.as_ptr(), Arc::as_ptr(body))) {
            return e.1.clone();
        }
    }
    let b = body.clone();
    let levels = Arc::new(py.detach(move || core::SurfaceLevels::new(&b)));
    let mut c = CACHE.lock().unwrap_or_else(|e| e.into_inner());
    c.push((Arc::downgrade(body), levels.clone()));
    levels
}

fn render_err(e: core::RenderError) -> CoreError {
    CoreError::Input(e.to_string())
}

/// Deliberately panics inside Rust (tests check it arrives as `InternalError`).
#[pyfunction]
fn _provoke_internal_error(py: Python<'_>) -> PyResult<()> {
    guard(py, || -> Result<(), CoreError> { panic!("deliberate panic for testing") })
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    kernels::register(m)?;
    adaptive::register(m)?;
    m.add_class::<Body>()?;
    m.add_class::<Material>()?;
    m.add_class::<Simulation>()?;
    m.add_function(wrap_pyfunction!(algorithm1_matrices, m)?)?;
    m.add_function(wrap_pyfunction!(hierarchical_to_nodal, m)?)?;
    m.add_function(wrap_pyfunction!(nodal_to_hierarchical, m)?)?;
    m.add_function(wrap_pyfunction!(_provoke_internal_error, m)?)?;
    m.add("BASES", core::Basis::NAMES.to_vec())?;
    m.add("LAWS", core::Law::NAMES.to_vec())?;
    Ok(())
}
