//! Building a body: validation of the parameters, the memory estimate, the fill of the
//! source, the octree, the hierarchy and the embedding of the surface.

use super::{Body, BodyError, BodyParams, Embedding, FillSource};
use crate::geometry::fill::{box_fill, default_samples, mesh_fill_checked};
use crate::geometry::lattice::MAX_SUPPORTED_LEVEL;
use crate::geometry::mesh::{MeshError, MeshReport, TriMesh};
use crate::geometry::octree::{Octree, RootCube};
use crate::geometry::shells::shell_fill;
use crate::geometry::voxels::voxel_fill;
use crate::geometry::winding::winding_fill;
use crate::hierarchy::Hierarchy;

impl Body {
    /// Builds a body from a fill source.
    pub fn new(source: FillSource, params: &BodyParams) -> Result<Self, BodyError> {
        if params.max_level > MAX_SUPPORTED_LEVEL.min(12) {
            return Err(BodyError::Level { level: params.max_level, max: 12 });
        }
        if !(0.0..1.0).contains(&params.fill_threshold) {
            return Err(BodyError::BadThreshold(params.fill_threshold));
        }
        if params.samples_per_cell == Some(0) {
            return Err(BodyError::NoSamples);
        }
        let (lo, hi, volume, area) = match &source {
            FillSource::Mesh(m, r) | FillSource::Shells(m, r) => {
                let (lo, hi) = m.bounding_box();
                (lo, hi, r.enclosed_volume, r.area)
            }
            FillSource::Box { lo, hi } => {
                if (0..3).any(|c| !(hi[c] > lo[c]) || !lo[c].is_finite() || !hi[c].is_finite()) {
                    return Err(BodyError::BadBox { lo: *lo, hi: *hi });
                }
                let e: Vec<f64> = (0..3).map(|c| hi[c] - lo[c]).collect();
                (*lo, *hi, e[0] * e[1] * e[2], 2.0 * (e[0] * e[1] + e[1] * e[2] + e[0] * e[2]))
            }
            FillSource::Voxels(g) => {
                let (lo, hi) = g.bounds();
                (lo, hi, g.volume(), g.boundary_area())
            }
            FillSource::Winding(m, r) => {
                // An open mesh's divergence volume is only indicative: bound it by its box.
                let (lo, hi) = m.bounding_box();
                let bbox: f64 = (0..3).map(|c| hi[c] - lo[c]).product();
                (lo, hi, r.divergence_volume.clamp(0.1 * bbox, bbox), r.area)
            }
        };
        if !(params.margin.is_finite() && params.margin >= 0.0) {
            return Err(BodyError::BadMargin(params.margin));
        }
        let root = params.root.unwrap_or_else(|| RootCube::around(lo, hi, params.margin));
        if !(root.size.is_finite() && root.size > 0.0) || root.origin.iter().any(|x| !x.is_finite()) {
            return Err(BodyError::BadRoot { size: root.size });
        }
        {
            // A body partly outside an explicit root cube would be silently clipped.
            let top: [f64; 3] = std::array::from_fn(|c| root.origin[c] + root.size);
            let tol = 1e-9 * root.size;
            let inside_any = (0..3).all(|c| hi[c] > root.origin[c] && lo[c] < top[c]);
            if inside_any && (0..3).any(|c| lo[c] < root.origin[c] - tol || hi[c] > top[c] + tol) {
                return Err(BodyError::OutsideRoot { lo, hi, root_lo: root.origin, root_hi: top });
            }
        }
        // Estimate before allocating: interior cells + a surface layer.
        let h = root.size / (1u64 << params.max_level) as f64;
        let estimated = (volume / h.powi(3) + 3.0 * area / (h * h)).min(8f64.powi(params.max_level as i32)) as u64 + 1;
        let bytes = estimated.saturating_mul(BYTES_PER_CELL_ESTIMATE);
        if bytes > params.memory_limit {
            return Err(BodyError::TooLarge {
                level: params.max_level,
                estimated_cells: estimated,
                bytes_gib: bytes as f64 / (1u64 << 30) as f64,
                limit_gib: params.memory_limit as f64 / (1u64 << 30) as f64,
            });
        }
        let (mut labels, mut winding) = (None, None);
        let fine = match &source {
            FillSource::Mesh(m, _) => {
                let k = params.samples_per_cell.unwrap_or_else(|| small_body_samples(default_samples(params.max_level), lo, hi, h));
                let (fine, check) = mesh_fill_checked(m, root.origin, root.size, params.max_level, k);
                // Folds and overlaps enclosing more than 0.1 % of the volume twice are refused;
                // smaller ones (a pleat of a few triangles) are filled as the union, which moves
                // the volume by less than the fill's own accuracy.
                if check.bad_rays > 0 && check.bad_volume > SELF_OVERLAP_TOLERANCE * volume {
                    // Shells nested inside the largest enclose exactly their own volume twice
                    // (to the rays' resolution); overlapping or folded ones a part of it.
                    let shells = m.shell_volumes();
                    let inner: f64 = shells.iter().skip(1).sum();
                    let fraction = check.bad_volume / volume;
                    return Err(BodyError::Mesh(if shells.len() >= 2 && (check.bad_volume - inner).abs() <= 0.05 * inner {
                        MeshError::NestedShells { shells: shells.len(), inner_volume: inner, fraction, point: check.example }
                    } else {
                        MeshError::SelfIntersecting { rays: check.bad_rays, fraction, point: check.example }
                    }));
                }
                fine
            }
            FillSource::Shells(m, _) => {
                let k = params.samples_per_cell.unwrap_or_else(|| small_body_samples(default_samples(params.max_level), lo, hi, h));
                let (fine, fills, _) = shell_fill(m, root.origin, root.size, params.max_level, k, params.fill_threshold, SELF_OVERLAP_TOLERANCE)?;
                labels = Some(fills);
                fine
            }
            FillSource::Box { lo, hi } => box_fill(*lo, *hi, root.origin, root.size, params.max_level),
            FillSource::Voxels(g) => {
                let (fine, fills) = voxel_fill(g, root.origin, root.size, params.max_level, params.fill_threshold);
                labels = Some(fills);
                fine
            }
            FillSource::Winding(m, r) => {
                let (fine, stats) = winding_fill(m, root.origin, root.size, params.max_level, params.samples_per_cell);
                let mut r = r.clone();
                r.fill_volume = fine.iter().map(|e| e.1).sum::<f64>() * h.powi(3);
                r.overlap_volume = stats.overlap_volume;
                r.negative_volume = stats.negative_volume;
                r.hole_rays = stats.hole_rays;
                winding = Some(r);
                fine
            }
        };
        let fine: Vec<(u64, f64)> = fine.into_iter().filter(|e| e.1 > params.fill_threshold).collect();
        if fine.is_empty() {
            let mut top = root.origin;
            for t in &mut top {
                *t += root.size;
            }
            return Err(BodyError::NoMaterial { lo: root.origin, hi: top });
        }
        let octree = Octree::from_fine(params.max_level, fine);
        let hierarchy = Hierarchy::new(&octree);
        let mut volume = volume;
        let (surface, report) = match source {
            FillSource::Mesh(m, r) => (m, Some(r)),
            FillSource::Shells(m, mut r) => {
                // The divergence volume counts an inner shell twice: the body is the union
                // of the outermost solids, the sum of the regions.
                volume = labels.as_ref().expect("set by the fill").volumes.iter().sum();
                r.enclosed_volume = volume;
                (m, Some(r))
            }
            FillSource::Box { lo, hi } => (box_surface(lo, hi, h), None),
            FillSource::Voxels(_) => (TriMesh { vertices: Vec::new(), triangles: Vec::new() }, None),
            FillSource::Winding(m, _) => {
                // A closed mesh encloses its divergence volume; an open one what the fill found.
                let w = winding.as_ref().expect("set by the fill");
                volume = if w.closed() { w.divergence_volume } else { w.fill_volume };
                (m, Some(w.mesh_report(volume)))
            }
        };
        let mut body =
            Body { root, octree, hierarchy, surface, mesh_report: report, source_volume: volume, embedding: Embedding::default(), labels, winding };
        body.embedding = Embedding::new(&body, &body.surface.vertices);
        Ok(body)
    }

    /// Rebuilds a body from its parts (as saved by a snapshot): the root cube, the active
    /// fine cells `(key, fill)` of level `max_level`, and the surface. Deterministic: the
    /// same parts give the same body, bit for bit.
    pub fn from_parts(
        root: RootCube,
        max_level: u32,
        fine: Vec<(u64, f64)>,
        surface: TriMesh,
        mesh_report: Option<MeshReport>,
        source_volume: f64,
    ) -> Result<Self, BodyError> {
        if max_level > MAX_SUPPORTED_LEVEL.min(12) {
            return Err(BodyError::Level { level: max_level, max: 12 });
        }
        if fine.is_empty() {
            let mut top = root.origin;
            for t in &mut top {
                *t += root.size;
            }
            return Err(BodyError::NoMaterial { lo: root.origin, hi: top });
        }
        let octree = Octree::from_fine(max_level, fine);
        let hierarchy = Hierarchy::new(&octree);
        let mut body =
            Body { root, octree, hierarchy, surface, mesh_report, source_volume, embedding: Embedding::default(), labels: None, winding: None };
        body.embedding = Embedding::new(&body, &body.surface.vertices);
        Ok(body)
    }
}

/// Largest doubly enclosed volume, relative to the mesh volume, filled as the union
/// instead of refused (see [`MeshError::SelfIntersecting`]).
pub const SELF_OVERLAP_TOLERANCE: f64 = 1e-3;

/// Rays per fine cell for a body only a few cells across in x or y: enough that at least
/// 64 rays cross its narrower xy extent (a body inside one cell gets an accurate fill
/// ratio), at most 1024 per cell and axis. Larger bodies keep `default`.
fn small_body_samples(default: u32, lo: [f64; 3], hi: [f64; 3], h: f64) -> u32 {
    let ext = (hi[0] - lo[0]).min(hi[1] - lo[1]);
    if !(ext > 0.0) || ext >= 4.0 * h {
        return default;
    }
    let want = (64.0 * h / ext).ceil().min(1024.0) as u32;
    default.max(want)
}

/// Rough memory per fine cell of the octree, hierarchy and embedding (bytes), used to
/// refuse a level before allocating it.
pub const BYTES_PER_CELL_ESTIMATE: u64 = 320;

/// A closed surface of the box `[lo, hi]` with vertices spaced about `h`
/// (at most 64 per edge), outward-oriented.
fn box_surface(lo: [f64; 3], hi: [f64; 3], h: f64) -> TriMesh {
    let seg: Vec<usize> = (0..3).map(|c| (((hi[c] - lo[c]) / h).round() as usize).clamp(1, 64)).collect();
    let mut verts: Vec<[f64; 3]> = Vec::new();
    let mut index = std::collections::HashMap::new();
    let mut vid = |i: usize, j: usize, k: usize, verts: &mut Vec<[f64; 3]>| -> i64 {
        *index.entry((i, j, k)).or_insert_with(|| {
            verts.push([
                lo[0] + (hi[0] - lo[0]) * i as f64 / seg[0] as f64,
                lo[1] + (hi[1] - lo[1]) * j as f64 / seg[1] as f64,
                lo[2] + (hi[2] - lo[2]) * k as f64 / seg[2] as f64,
            ]);
            verts.len() as i64 - 1
        })
    };
    let mut tris: Vec<[i64; 3]> = Vec::new();
    // For each face: axis `c` fixed at 0 or seg[c]; (u, v) the other two axes, right-handed.
    for c in 0..3 {
        let (u, v) = ((c + 1) % 3, (c + 2) % 3);
        for side in 0..2 {
            let fixed = side * seg[c];
            for a in 0..seg[u] {
                for b in 0..seg[v] {
                    let mut q = |da: usize, db: usize, verts: &mut Vec<[f64; 3]>| {
                        let mut ijk = [0usize; 3];
                        ijk[c] = fixed;
                        ijk[u] = a + da;
                        ijk[v] = b + db;
                        vid(ijk[0], ijk[1], ijk[2], verts)
                    };
                    let p00 = q(0, 0, &mut verts);
                    let p10 = q(1, 0, &mut verts);
                    let p01 = q(0, 1, &mut verts);
                    let p11 = q(1, 1, &mut verts);
                    if side == 1 {
                        tris.push([p00, p10, p11]);
                        tris.push([p00, p11, p01]);
                    } else {
                        tris.push([p00, p11, p10]);
                        tris.push([p00, p01, p11]);
                    }
                }
            }
        }
    }
    TriMesh::new(verts, &tris).expect("generated box surface is closed").0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_body_volume_and_counts() {
        let p = BodyParams { max_level: 3, root: Some(RootCube { origin: [0.0; 3], size: 1.0 }), ..Default::default() };
        let b = Body::new(FillSource::Box { lo: [0.0; 3], hi: [1.0; 3] }, &p).unwrap();
        assert_eq!(b.octree.fine_cells(), 512);
        assert_eq!(b.node_count(), 729);
        assert!((b.fill_volume(3) - 1.0).abs() < 1e-12);
        assert!((b.fill_volume(0) - 1.0).abs() < 1e-12);
        assert_eq!(b.hierarchy.n_coefficients, 729);
        let s = &b.surface;
        assert!((s.signed_volume() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn partial_box_fill_is_exact() {
        let p = BodyParams { max_level: 2, root: Some(RootCube { origin: [0.0; 3], size: 4.0 }), ..Default::default() };
        let b = Body::new(FillSource::Box { lo: [0.0; 3], hi: [4.0, 1.0, 0.5] }, &p).unwrap();
        assert!((b.fill_volume(2) - 2.0).abs() < 1e-12);
        assert!((b.fill_volume(0) - 2.0).abs() < 1e-12);
    }

    #[test]
    fn too_large_is_refused_before_allocating() {
        let p = BodyParams { max_level: 12, memory_limit: 1 << 30, ..Default::default() };
        let e = Body::new(FillSource::Box { lo: [0.0; 3], hi: [1.0; 3] }, &p).unwrap_err();
        assert!(matches!(e, BodyError::TooLarge { .. }), "{e}");
    }

    fn cube(scale: f64, offset: f64) -> (Vec<[f64; 3]>, Vec<[i64; 3]>) {
        let v = (0..8).map(|a| [(a & 1) as f64, ((a >> 1) & 1) as f64, ((a >> 2) & 1) as f64].map(|x| x * scale + offset)).collect();
        let f = vec![
            [0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4],
            [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5],
        ];
        (v, f)
    }

    fn mesh_body(v: Vec<[f64; 3]>, f: &[[i64; 3]], p: &BodyParams) -> Result<Body, BodyError> {
        let (m, r) = TriMesh::new(v, f)?;
        Body::new(FillSource::Mesh(m, r), p)
    }

    #[test]
    fn overlapping_shells_are_refused_and_a_single_one_is_not() {
        let (mut v, mut f) = cube(1.0, 0.0);
        let p = BodyParams { max_level: 4, ..Default::default() };
        assert!(mesh_body(v.clone(), &f, &p).is_ok());
        let (v2, f2) = cube(1.0, 0.5);
        f.extend(f2.iter().map(|t| t.map(|i| i + 8)));
        v.extend(v2);
        match mesh_body(v, &f, &p) {
            Err(BodyError::Mesh(MeshError::SelfIntersecting { fraction, .. })) => {
                // The overlap [0.5, 1]^3 is 1/16 of the enclosed volume 2.
                assert!((fraction - 0.0625).abs() < 0.005, "{fraction}");
            }
            other => panic!("expected SelfIntersecting, got {:?}", other.map(|_| ())),
        }
    }

    #[test]
    fn nested_shells_are_told_apart_from_overlapping_ones() {
        let p = BodyParams { max_level: 4, ..Default::default() };
        let (mut v, mut f) = cube(1.0, 0.0);
        let (v2, f2) = cube(0.5, 0.25);
        f.extend(f2.iter().map(|t| t.map(|i| i + 8)));
        v.extend(v2);
        match mesh_body(v, &f, &p) {
            Err(BodyError::Mesh(MeshError::NestedShells { shells: 2, inner_volume, .. })) => assert!((inner_volume - 0.125).abs() < 1e-12),
            other => panic!("expected NestedShells, got {:?}", other.map(|_| ())),
        }
    }

    #[test]
    fn body_inside_one_cell_and_outside_the_root() {
        let root = Some(RootCube { origin: [0.0; 3], size: 1.0 });
        let p = BodyParams { max_level: 3, root, ..Default::default() };
        let (v, f) = cube(0.01, 0.3);
        let b = mesh_body(v, &f, &p).unwrap();
        assert_eq!(b.octree.fine_cells(), 1);
        assert!((b.fill_volume(3) / 1e-6 - 1.0).abs() < 1e-3);
        let (v, f) = cube(1.0, 0.5);
        assert!(matches!(mesh_body(v, &f, &p), Err(BodyError::OutsideRoot { .. })));
        let (v, f) = cube(1.0, 0.0); // exactly on the root's faces: inside
        assert!((mesh_body(v, &f, &p).unwrap().fill_volume(3) - 1.0).abs() < 1e-12);
    }
}

