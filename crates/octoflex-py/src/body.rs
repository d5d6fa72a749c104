//! `Body`: the octree of the volume inside a closed surface (or a box).

use crate::conversion::{mesh_arrays, rows_to_array2, vec3};
use crate::errors::{guard, Error};
use crate::images;
use crate::info;
use numpy::{PyArray1, PyArray2};
use octoflex_core as core;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::sync::Arc;

/// A deformable body: octree of the volume inside a closed surface (or a box).
#[pyclass(module = "octoflex._core", frozen)]
pub struct Body {
    pub inner: Arc<core::Body>,
}

pub(crate) fn body_params(max_level: u32, root: Option<(Vec<f64>, f64)>, margin: f64, fill_threshold: f64, samples: Option<u32>, limit_gib: f64) -> Result<core::BodyParams, Error> {
    let root = match root {
        Some((o, s)) => Some(core::RootCube { origin: vec3(&o, "root origin")?, size: s }),
        None => None,
    };
    // GiB to bytes: only a positive number converts.
    if !(limit_gib.is_finite() && limit_gib > 0.0) {
        return Err(Error::Input(format!("memory_limit_gib must be > 0, got {limit_gib}")));
    }
    Ok(core::BodyParams { max_level, root, margin, fill_threshold, samples_per_cell: samples, memory_limit: (limit_gib * (1u64 << 30) as f64) as u64 })
}

#[pymethods]
impl Body {
    /// Builds a body from a triangle surface: `vertices` float (n, 3), `triangles` int
    /// (m, 3), any array-like. `repair`: "auto" (default) fills a clean closed mesh exactly
    /// and any other (open, non-manifold, inconsistently oriented, self-intersecting, several
    /// shells) by the generalized winding number, with an `OctoflexWarning` and the findings
    /// in `mesh_report()["repair"]`; "winding" always uses the winding number; "none"
    /// refuses meshes that are not clean and closed (`MeshError`). `regions="shells"`: a
    /// clean closed mesh of nested closed shells (an organ surface with a tumour surface
    /// inside) gives a region per shell, its solid less the shells inside it, with the exact
    /// fill of each; the shells sorted by nesting depth, then by decreasing volume, then by
    /// their first triangle are the labels 1, 2, ... (organ = 1, tumour = 2), for
    /// `Simulation(..., regions={2: Material(...)})`. Shells that intersect, or inside-out
    /// ones (cavities), are refused (`MeshError`).
    #[staticmethod]
    #[pyo3(signature = (vertices, triangles, max_level=5, root=None, margin=0.05, fill_threshold=0.0, samples_per_cell=None, memory_limit_gib=8.0, repair="auto", regions=None))]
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
        repair: &str,
        regions: Option<&str>,
    ) -> PyResult<Self> {
        let (verts, tris) = mesh_arrays(vertices, triangles)?;
        let params = body_params(max_level, root, margin, fill_threshold, samples_per_cell, memory_limit_gib)?;
        let repair = images::parse_repair(repair)?;
        match regions {
            None => images::mesh_body(py, verts, tris, params, repair),
            Some("shells") => images::shells_body(py, verts, tris, params, repair),
            Some(other) => Err(Error::Input(format!("regions must be \"shells\" (a region per nested closed shell) or left out (one material), got {other:?}")).into()),
        }
    }

    /// Builds a body from a label image: `labels` an integer array of shape (nx, ny, nz),
    /// `affine` float64 (4, 4) mapping voxel indices to metres (`x = A [i, j, k, 1]`; axis
    /// flips and permutations allowed, an oblique affine is refused), `select` the labels
    /// forming the body (default: every non-zero label). Each fine cell's fill is the exact
    /// overlap of the voxels with it, so every label's fill volume equals its voxel count
    /// times the voxel volume at every level. The surface is marching cubes of the selected
    /// labels ("union", one surface) or of each ("labels"), Taubin-smoothed `smoothing` times
    /// and rescaled to keep each volume. A float image is refused unless `threshold` is
    /// given (voxels >= threshold form label 1). See `octoflex.load_body` for files.
    #[staticmethod]
    #[pyo3(signature = (labels, affine, select=None, max_level=5, root=None, margin=0.05, fill_threshold=0.0, memory_limit_gib=8.0, surface="union", smoothing=10, threshold=None))]
    #[allow(clippy::too_many_arguments)]
    fn from_labels(
        py: Python<'_>,
        labels: &Bound<'_, PyAny>,
        affine: &Bound<'_, PyAny>,
        select: Option<&Bound<'_, PyAny>>,
        max_level: u32,
        root: Option<(Vec<f64>, f64)>,
        margin: f64,
        fill_threshold: f64,
        memory_limit_gib: f64,
        surface: &str,
        smoothing: usize,
        threshold: Option<f64>,
    ) -> PyResult<Self> {
        images::from_labels(py, labels, affine, select, max_level, root, margin, fill_threshold, memory_limit_gib, surface, smoothing, threshold)
    }

    /// Label values of a body from a label image or of the regions of a mesh's shells (None
    /// for other bodies).
    #[getter]
    fn labels(&self) -> Option<Vec<i64>> {
        self.inner.labels.as_ref().map(|l| l.labels.clone())
    }

    /// Per label of a body from a label image: `{"5": {"voxels", "volume", "fill_volume"}}`
    /// (m³, fill volume at the finest level); per region of a mesh's shells
    /// `{"1": {"volume", "fill_volume"}}` (the volume the shell encloses less its inner
    /// shells'); None for other bodies.
    fn label_stats<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        images::label_stats(py, &self.inner)
    }

    /// Fill fraction of `label` in each active cell of `level`, float64 (n,), aligned with
    /// `fill(level)` (the labels' fractions add up to it).
    fn label_fill<'py>(&self, py: Python<'py>, label: i64, level: u32) -> PyResult<Bound<'py, PyArray1<f64>>> {
        images::label_fill(py, &self.inner, label, level)
    }

    /// Sides of the image ("x-", "x+", ..., world axes) the labels reach: the body is cut
    /// there. None for bodies not from images.
    #[getter]
    fn touches_border(&self) -> Option<Vec<String>> {
        images::touches_border(&self.inner)
    }

    /// Builds a body filling the axis-aligned box `[lo, hi]` (exact fill ratios).
    #[staticmethod]
    #[pyo3(signature = (lo, hi, max_level=3, root=None, margin=0.0, memory_limit_gib=8.0))]
    fn box_(py: Python<'_>, lo: Vec<f64>, hi: Vec<f64>, max_level: u32, root: Option<(Vec<f64>, f64)>, margin: f64, memory_limit_gib: f64) -> PyResult<Self> {
        let params = body_params(max_level, root, margin, 0.0, None, memory_limit_gib)?;
        let source = core::FillSource::Box { lo: vec3(&lo, "lo")?, hi: vec3(&hi, "hi")? };
        let body = py.detach(|| guard(|| Ok(core::Body::new(source, &params)?)))?;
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
        let rows: Vec<[i64; 3]> = keys.iter().map(|&k| core::unpack_key(k).map(|c| c as i64)).collect();
        Ok(rows_to_array2(py, &rows))
    }

    /// Fill ratio of each active cell of a level, float64 (n,).
    fn fill<'py>(&self, py: Python<'py>, level: u32) -> PyResult<Bound<'py, PyArray1<f64>>> {
        self.check_level(level)?;
        Ok(PyArray1::from_slice(py, &self.inner.octree.levels[level as usize].fill))
    }

    /// Rest positions of the fine nodes, float64 (n, 3).
    fn node_positions<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let rows: Vec<[f64; 3]> = (0..self.inner.node_count()).map(|i| self.inner.node_position(i)).collect();
        rows_to_array2(py, &rows)
    }

    /// Node indices of each fine cell, int64 (n, 8), local order `ix + 2 iy + 4 iz`.
    fn cell_nodes<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<i64>> {
        let rows: Vec<[i64; 8]> = self.inner.cell_nodes().iter().map(|r| r.map(|x| x as i64)).collect();
        rows_to_array2(py, &rows)
    }

    /// Rest surface vertices, float64 (n, 3).
    #[getter]
    fn surface_vertices<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        rows_to_array2(py, &self.inner.surface.vertices)
    }

    /// Surface triangles, int64 (m, 3).
    #[getter]
    fn surface_triangles<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<i64>> {
        let rows: Vec<[i64; 3]> = self.inner.surface.triangles.iter().map(|r| r.map(|x| x as i64)).collect();
        rows_to_array2(py, &rows)
    }

    /// Per-level statistics: list of dicts with `level, cell_size, active_cells,
    /// full_cells, vertices, new_vertices (hierarchical coefficients), fill_volume`.
    fn level_stats<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyDict>>> {
        self.inner.level_stats().iter().map(|s| info::level_stats(py, s)).collect()
    }

    /// Mesh validation report (None for boxes and images): welded, dropped, flipped, volume,
    /// area; for a mesh filled by the winding number also "repair" (what it found).
    fn mesh_report<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        let Some(r) = &self.inner.mesh_report else { return Ok(None) };
        let d = info::mesh_report(py, r)?;
        if let Some(w) = &self.inner.winding {
            d.set_item("repair", images::repair_dict(py, w)?)?;
        }
        Ok(Some(d))
    }

    /// Bytes held by the octree, hierarchy and embedding.
    fn memory_bytes(&self) -> usize {
        self.inner.memory_bytes()
    }

    fn __repr__(&self) -> String {
        let b = &self.inner;
        format!("Body(max_level={}, fine_cells={}, nodes={}, coefficients={})", b.max_level(), b.octree.fine_cells(), b.node_count(), b.hierarchy.n_coefficients)
    }
}

impl Body {
    fn check_level(&self, level: u32) -> Result<(), Error> {
        let max = self.inner.max_level();
        if level > max {
            return Err(Error::Input(format!("level {level} is out of range: this body has levels 0..={max}")));
        }
        Ok(())
    }
}
