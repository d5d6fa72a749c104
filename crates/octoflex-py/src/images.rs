//! The binding's part of bodies from label images (exact voxel fill per label, a marching-cubes
//! surface made in Python) and of meshes as they come (generalized winding-number fill).
//! Kept apart from `lib.rs` so that the per-class split can move it whole.

use crate::body::{body_params, Body};
use crate::conversion::vec3;
use crate::errors::{guard, Error};
use numpy::ndarray::Array1;
use numpy::{IntoPyArray, PyArray1, PyReadonlyArray2, PyReadonlyArray3, PyUntypedArrayMethods};
use octoflex_core as core;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::sync::Arc;

/// Issues an `octoflex.errors.OctoflexWarning`.
fn warn(py: Python<'_>, message: &str) -> PyResult<()> {
    let category = py.import("octoflex.errors")?.getattr("OctoflexWarning")?;
    py.import("warnings")?.getattr("warn")?.call1((message, category, 1))?;
    Ok(())
}

/// Runs a body construction without the GIL, a panic becoming `InternalError`.
fn build_detached(py: Python<'_>, f: impl FnOnce() -> Result<core::Body, Error> + Send) -> PyResult<core::Body> {
    Ok(py.detach(|| guard(f))?)
}

/// `Body.from_labels`: see its docstring in `lib.rs`.
#[allow(clippy::too_many_arguments)]
pub(super) fn from_labels(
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
) -> PyResult<Body> {
    let images = py.import("octoflex.images")?;
    if !matches!(surface, "union" | "labels") {
        return Err(Error::Input(format!("surface must be \"union\" (one surface around the selected labels) or \"labels\" (one per label), got {surface:?}")).into());
    }
    // Checks, reorients to world-aligned axes and numbers the selected labels 1..=L.
    let prepared = images.getattr("prepare_labels")?.call1((labels, affine, select, threshold))?;
    let (index_obj, origin, spacing, values): (Bound<'_, PyAny>, Vec<f64>, Vec<f64>, Vec<i64>) = prepared.extract()?;
    let index: PyReadonlyArray3<'_, u16> = index_obj.extract()?;
    let shape = index.shape();
    let dims = [shape[0], shape[1], shape[2]];
    let flat: Vec<u16> = index.as_array().iter().copied().collect();
    let params = body_params(max_level, root, margin, fill_threshold, None, memory_limit_gib)?;
    let grid = guard(|| {
        let o = vec3(&origin, "origin")?;
        let s = vec3(&spacing, "spacing")?;
        core::VoxelGrid::new(flat, dims, o, s, values).map_err(|e| Error::Body(e.into()))
    })?;
    // The memory estimate comes first inside Body::new, before the fill allocates.
    let mut body = build_detached(py, move || Ok(core::Body::new(core::FillSource::Voxels(grid), &params)?))?;
    let (v, f): (PyReadonlyArray2<'_, f64>, PyReadonlyArray2<'_, i64>) =
        images.getattr("label_surface")?.call1((&index_obj, origin, spacing, surface == "labels", smoothing))?.extract()?;
    let vertices: Vec<[f64; 3]> = v.as_array().rows().into_iter().map(|r| [r[0], r[1], r[2]]).collect();
    let nv = vertices.len() as i64;
    let mut triangles = Vec::with_capacity(f.as_array().nrows());
    for r in f.as_array().rows() {
        if r.iter().any(|&i| i < 0 || i >= nv) {
            return Err(Error::Internal("the label surface refers to a vertex it does not have".into()).into());
        }
        triangles.push([r[0] as u32, r[1] as u32, r[2] as u32]);
    }
    py.detach(|| body.set_surface(core::TriMesh { vertices, triangles }));
    let border = touches_border(&body);
    if let Some(sides) = border.filter(|s| !s.is_empty()) {
        warn(
            py,
            &format!(
                "the selected labels reach the image border ({}): the body is cut flat there, as the image shows nothing beyond; \
                 a larger field of view gives the whole organ",
                sides.join(", ")
            ),
        )?;
    }
    Ok(Body { inner: Arc::new(body) })
}

/// How `Body.from_mesh` treats a mesh that is not a clean closed surface.
#[derive(Clone, Copy, PartialEq)]
pub(super) enum Repair {
    /// Refuse it (`MeshError`), as for any other bad mesh.
    None,
    /// Exact fill when clean and closed; otherwise the winding-number fill, with a warning.
    Auto,
    /// Always the winding-number fill.
    Winding,
}

pub(super) fn parse_repair(s: &str) -> Result<Repair, Error> {
    match s {
        "none" => Ok(Repair::None),
        "auto" => Ok(Repair::Auto),
        "winding" => Ok(Repair::Winding),
        _ => Err(Error::Input(format!(
            "repair must be \"auto\" (exact fill of clean closed meshes, winding-number fill of the others), \"winding\" (always the winding number) or \"none\" (refuse meshes that are not clean and closed), got {s:?}"
        ))),
    }
}

/// Builds a body from a surface according to `repair`.
pub(super) fn mesh_body(py: Python<'_>, verts: Vec<[f64; 3]>, tris: Vec<[i64; 3]>, params: core::BodyParams, repair: Repair) -> PyResult<Body> {
    let body = build_detached(py, move || {
        let winding = |verts: Vec<[f64; 3]>| -> Result<core::Body, Error> {
            let (m, r) = core::soup(verts, &tris)?;
            Ok(core::Body::new(core::FillSource::Winding(m, r), &params)?)
        };
        if repair == Repair::Winding {
            return winding(verts);
        }
        let fallback = repair == Repair::Auto;
        let copy = if fallback { verts.clone() } else { Vec::new() };
        match core::TriMesh::new(verts, &tris) {
            Ok((mesh, report)) => match core::Body::new(core::FillSource::Mesh(mesh, report), &params) {
                Err(core::BodyError::Mesh(core::MeshError::SelfIntersecting { .. } | core::MeshError::NestedShells { .. })) if fallback => winding(copy),
                other => Ok(other?),
            },
            Err(core::MeshError::NotClosed { .. } | core::MeshError::NonManifold { .. } | core::MeshError::InconsistentOrientation { .. }) if fallback => winding(copy),
            Err(e) => Err(e.into()),
        }
    })?;
    if repair == Repair::Auto {
        if let Some(w) = &body.winding {
            warn(py, &format!("{}; see Body.mesh_report()[\"repair\"], or pass repair=\"none\" to refuse such meshes", describe(w)))?;
        }
    }
    Ok(Body { inner: Arc::new(body) })
}

/// Builds a body of a region per nested shell (`Body.from_mesh(..., regions="shells")`):
/// the mesh must be clean and closed, as the regions come from the exact fill.
pub(super) fn shells_body(py: Python<'_>, verts: Vec<[f64; 3]>, tris: Vec<[i64; 3]>, params: core::BodyParams, repair: Repair) -> PyResult<Body> {
    if repair == Repair::Winding {
        return Err(Error::Input("regions=\"shells\" needs the exact fill of a clean closed mesh; the winding-number fill (repair=\"winding\") gives one region: leave repair out or drop regions".into()).into());
    }
    let body = build_detached(py, move || {
        // No winding-number fallback: a mesh that is not clean and closed is refused as it is.
        let (mesh, report) = core::TriMesh::new(verts, &tris)?;
        Ok(core::Body::new(core::FillSource::Shells(mesh, report), &params)?)
    })?;
    Ok(Body { inner: Arc::new(body) })
}

/// One sentence on what the winding-number fill met.
fn describe(w: &core::WindingReport) -> String {
    let mut found = Vec::new();
    if w.boundary_edges > 0 {
        found.push(format!("{} boundary edges in {} holes", w.boundary_edges, w.holes));
    }
    if w.non_manifold_edges > 0 {
        found.push(format!("{} non-manifold edges", w.non_manifold_edges));
    }
    if w.reoriented_triangles > 0 {
        found.push(format!("{} triangles oriented against their neighbours (turned)", w.reoriented_triangles));
    }
    if w.overlap_volume > 0.0 {
        found.push(format!("{:.3} % of the volume enclosed twice (overlapping or nested shells, filled as their union)", 100.0 * w.overlap_volume / w.fill_volume.max(f64::MIN_POSITIVE)));
    }
    if w.negative_volume > 0.0 {
        found.push(format!("{:.3e} m^3 of inside-out volume (left empty)", w.negative_volume));
    }
    if found.is_empty() {
        found.push("nothing to repair".into());
    }
    format!(
        "the mesh is not a clean closed surface ({}; {} component{}): filled by the generalized winding number (inside where w >= 1/2), volume {:.6e} m^3",
        found.join(", "),
        w.components,
        if w.components == 1 { "" } else { "s" },
        w.fill_volume
    )
}

/// The winding report as a dict (for `Body.mesh_report()["repair"]`).
pub(super) fn repair_dict<'py>(py: Python<'py>, w: &core::WindingReport) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("method", "winding")?;
    d.set_item("boundary_edges", w.boundary_edges)?;
    d.set_item("holes", w.holes)?;
    d.set_item("non_manifold_edges", w.non_manifold_edges)?;
    d.set_item("inconsistent_edges", w.inconsistent_edges)?;
    d.set_item("reoriented_triangles", w.reoriented_triangles)?;
    d.set_item("components", w.components)?;
    d.set_item("divergence_volume", w.divergence_volume)?;
    d.set_item("fill_volume", w.fill_volume)?;
    d.set_item("overlap_volume", w.overlap_volume)?;
    d.set_item("negative_volume", w.negative_volume)?;
    d.set_item("hole_rays", w.hole_rays)?;
    d.set_item("summary", describe(w))?;
    Ok(d)
}

/// Sides of the image the labels reach, as `"x-"`, `"x+"`, ...; `None` for bodies not from images.
pub(super) fn touches_border(body: &core::Body) -> Option<Vec<String>> {
    let lf = body.labels.as_ref().filter(|lf| !lf.from_shells())?;
    let names = ["x-", "x+", "y-", "y+", "z-", "z+"];
    Some(names.iter().zip(lf.touches_border).filter(|(_, t)| *t).map(|(n, _)| n.to_string()).collect())
}

/// Per label: voxels, their volume and the fill volume at the finest level.
pub(super) fn label_stats<'py>(py: Python<'py>, body: &core::Body) -> PyResult<Option<Bound<'py, PyDict>>> {
    let Some(lf) = &body.labels else { return Ok(None) };
    let out = PyDict::new(py);
    let l = body.max_level();
    let h3 = body.cell_size(l).powi(3);
    for (i, &label) in lf.labels.iter().enumerate() {
        let fill = core::label_fill(body, i, l).expect("label index and level in range");
        let d = PyDict::new(py);
        if !lf.from_shells() {
            d.set_item("voxels", lf.voxels[i])?;
        }
        d.set_item("volume", lf.volumes[i])?;
        d.set_item("fill_volume", fill.iter().sum::<f64>() * h3)?;
        out.set_item(label.to_string(), d)?;
    }
    Ok(Some(out))
}

/// Fill fraction of one label in every active cell of a level, float64 (n,).
pub(super) fn label_fill<'py>(py: Python<'py>, body: &core::Body, label: i64, level: u32) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let Some(lf) = &body.labels else {
        return Err(Error::Input("this body has no labels: label fills exist for bodies from label images (Body.from_labels) or from meshes of nested shells (Body.from_mesh(..., regions=\"shells\"))".into()).into());
    };
    let Some(i) = lf.labels.iter().position(|&l| l == label) else {
        return Err(Error::Input(format!("label {label} is not part of this body: its labels are {:?}", lf.labels)).into());
    };
    if level > body.max_level() {
        return Err(Error::Input(format!("level {level} is out of range: this body has levels 0..={}", body.max_level())).into());
    }
    let fill = core::label_fill(body, i, level).expect("label index and level in range");
    Ok(Array1::from_vec(fill).into_pyarray(py))
}
