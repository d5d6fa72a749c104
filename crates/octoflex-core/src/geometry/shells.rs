//! Regions of a clean closed mesh made of nested closed shells (an organ surface with a
//! tumour surface inside it): a region per shell, by nesting.
//!
//! Each shell `s` (connected component of the mesh) is filled alone by the exact fill of a
//! closed mesh ([`mesh_fill_checked`]), `φ_s` per fine cell. Shell `j` lies inside shell `i`
//! when the fill of the pair encloses all of `j`'s fill twice (`i ∩ j = j`), outside it when
//! it encloses none twice; anything between is refused (the shells intersect). The parent
//! of a shell is the smallest shell it lies inside, and its region is its solid less its
//! children's,
//!
//! ```text
//! fill_{C,s} = φ_s(C) − Σ_{c child of s} φ_c(C),
//! ```
//!
//! so every region's fill volume is its shell's fill volume less its children's (to
//! round-off, at every level, the coarse fills being means of the fine ones), and the
//! regions of a cell add up to its fill. The rays of every shell's fill are those of the
//! whole mesh, so a clean closed mesh keeps the accuracy of its own fill.
//!
//! **Numbering**: the shells sorted by nesting depth (0 for a shell inside no other), then
//! by decreasing enclosed volume, then by the order of their first triangle in the mesh,
//! get the labels 1, 2, 3, ... in that order: an organ with a tumour inside is region 1
//! (the organ less the tumour) and region 2 (the tumour).

use super::fill::mesh_fill_checked;
use super::mesh::{MeshError, TriMesh};
use super::voxels::LabelFills;

/// Largest doubly enclosed volume, relative to the smaller shell's, between two shells
/// taken as apart (or as nested, when that much of the smaller one is not enclosed twice):
/// the resolution of the rays on touching shells.
pub const SHELL_OVERLAP_TOLERANCE: f64 = 1e-3;

/// One shell of the mesh and its region.
#[derive(Debug, Clone, PartialEq)]
pub struct ShellRegion {
    /// The region's label (see the module docs for the numbering).
    pub label: i64,
    /// The first triangle of the shell in the mesh (how the user finds it).
    pub first_triangle: usize,
    /// Volume the shell encloses (divergence theorem, m³).
    pub shell_volume: f64,
    /// Label of the smallest shell this one lies inside, if any.
    pub parent: Option<i64>,
}

/// The fine cells `(key, fill)` with fill above `threshold` (sorted by key), their regions'
/// fills (label values 1, 2, ...; `volumes` the shells' volumes less their children's,
/// no voxels) and the shells. `samples` rays per cell and axis, as for
/// [`mesh_fill_checked`]; `overlap_tolerance` the doubly enclosed volume fraction of one
/// shell accepted as a fold (see [`MeshError::SelfIntersecting`]).
pub fn shell_fill(
    mesh: &TriMesh,
    origin: [f64; 3],
    size: f64,
    max_level: u32,
    samples: u32,
    threshold: f64,
    overlap_tolerance: f64,
) -> Result<(Vec<(u64, f64)>, LabelFills, Vec<ShellRegion>), MeshError> {
    let (shell, count) = mesh.shells();
    let h3 = (size / (1u64 << max_level) as f64).powi(3);
    // Shells are numbered in the order of their first triangles.
    let mut first = Vec::with_capacity(count);
    for (t, &s) in shell.iter().enumerate() {
        if s as usize == first.len() {
            first.push(t);
        }
    }
    let meshes: Vec<TriMesh> = (0..count as u32).map(|s| mesh.submesh(&shell, |x| x == s)).collect();
    let volumes: Vec<f64> = meshes.iter().map(|m| m.signed_volume()).collect();
    let bounds: Vec<([f64; 3], [f64; 3])> = meshes.iter().map(|m| m.bounding_box()).collect();
    let mut fills = Vec::with_capacity(count);
    for (s, m) in meshes.iter().enumerate() {
        if volumes[s] <= 0.0 {
            return Err(MeshError::InsideOutShell { triangle: first[s], volume: volumes[s] });
        }
        let (fill, check) = mesh_fill_checked(m, origin, size, max_level, samples);
        if check.bad_rays > 0 && check.bad_volume > overlap_tolerance * volumes[s] {
            return Err(MeshError::SelfIntersecting { rays: check.bad_rays, fraction: check.bad_volume / volumes[s], point: check.example });
        }
        if fill.is_empty() {
            return Err(MeshError::UnresolvedShell { triangle: first[s], volume: volumes[s], level: max_level });
        }
        fills.push(fill);
    }
    let fill_volume: Vec<f64> = fills.iter().map(|f| f.iter().map(|e| e.1).sum::<f64>() * h3).collect();
    // inside[j] = the shells j lies inside (found from the pairs whose boxes overlap).
    let mut inside: Vec<Vec<usize>> = vec![Vec::new(); count];
    for i in 0..count {
        for j in 0..count {
            // Each pair once, `j` the smaller (ties by index).
            if (volumes[j], j) >= (volumes[i], i) || !(0..3).all(|c| bounds[j].0[c] <= bounds[i].1[c] && bounds[i].0[c] <= bounds[j].1[c]) {
                continue;
            }
            let pair = mesh.submesh(&shell, |x| x == i as u32 || x == j as u32);
            let (_, check) = mesh_fill_checked(&pair, origin, size, max_level, samples);
            let fraction = check.bad_volume / fill_volume[j];
            if fraction >= 1.0 - SHELL_OVERLAP_TOLERANCE {
                inside[j].push(i);
            } else if fraction > SHELL_OVERLAP_TOLERANCE {
                return Err(MeshError::ShellsIntersect { a: first[i].min(first[j]), b: first[i].max(first[j]), fraction, point: check.example });
            }
        }
    }
    let parent: Vec<Option<usize>> = inside.iter().map(|c| c.iter().copied().min_by(|&a, &b| volumes[a].total_cmp(&volumes[b]).then(a.cmp(&b)))).collect();
    let depth: Vec<usize> = inside.iter().map(|c| c.len()).collect();
    let mut order: Vec<usize> = (0..count).collect();
    order.sort_by(|&a, &b| depth[a].cmp(&depth[b]).then(volumes[b].total_cmp(&volumes[a])).then(first[a].cmp(&first[b])));
    let mut index = vec![0u16; count];
    for (k, &s) in order.iter().enumerate() {
        index[s] = k as u16;
    }
    // Each shell's fill to its region, less to its parent's; summed per (cell, region) in
    // label order, so the result does not depend on the order of the shells in the file.
    let mut terms: Vec<(u64, u16, f64)> = Vec::with_capacity(fills.iter().map(|f| 2 * f.len()).sum());
    for &s in &order {
        for &(key, f) in &fills[s] {
            terms.push((key, index[s], f));
            if let Some(p) = parent[s] {
                terms.push((key, index[p], -f));
            }
        }
    }
    terms.sort_by_key(|t| (t.0, t.1));
    let regions: Vec<ShellRegion> = order
        .iter()
        .map(|&s| ShellRegion { label: index[s] as i64 + 1, first_triangle: first[s], shell_volume: volumes[s], parent: parent[s].map(|p| index[p] as i64 + 1) })
        .collect();
    let mut region_volume: Vec<f64> = order.iter().map(|&s| volumes[s]).collect();
    for &s in &order {
        if let Some(p) = parent[s] {
            region_volume[index[p] as usize] -= volumes[s];
        }
    }
    let mut out = LabelFills {
        labels: regions.iter().map(|r| r.label).collect(),
        volumes: region_volume,
        voxels: Vec::new(),
        voxel_volume: 0.0,
        touches_border: [false; 6],
        cell_label: Vec::new(),
        mixed_cells: Vec::new(),
        mixed_ptr: vec![0],
        mixed_parts: Vec::new(),
    };
    let mut fine = Vec::new();
    let mut parts: Vec<(u16, f64)> = Vec::new();
    let mut t = 0;
    while t < terms.len() {
        let key = terms[t].0;
        parts.clear();
        while t < terms.len() && terms[t].0 == key {
            let (l, mut f) = (terms[t].1, 0.0);
            while t < terms.len() && terms[t].0 == key && terms[t].1 == l {
                f += terms[t].2;
                t += 1;
            }
            // What an inner shell leaves of a full cell of its parent is round-off.
            if f > 1e-12 {
                parts.push((l, f));
            }
        }
        let total: f64 = parts.iter().map(|p| p.1).sum();
        if parts.is_empty() || total <= threshold {
            continue;
        }
        let cell = fine.len() as u32;
        fine.push((key, total.min(1.0)));
        if parts.len() == 1 {
            out.cell_label.push(parts[0].0);
        } else {
            out.cell_label.push(LabelFills::MIXED);
            out.mixed_cells.push(cell);
            out.mixed_parts.extend_from_slice(&parts);
            out.mixed_ptr.push(out.mixed_parts.len() as u32);
        }
    }
    Ok((fine, out, regions))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::fill::mesh_fill;

    /// An axis-aligned box `[lo, hi]` as a closed, outward mesh.
    fn cuboid(lo: [f64; 3], hi: [f64; 3]) -> (Vec<[f64; 3]>, Vec<[i64; 3]>) {
        let v = (0..8).map(|a: usize| std::array::from_fn(|c| if (a >> c) & 1 == 1 { hi[c] } else { lo[c] })).collect();
        let f = vec![[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4], [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]];
        (v, f)
    }

    fn join(parts: &[(Vec<[f64; 3]>, Vec<[i64; 3]>)]) -> TriMesh {
        let (mut v, mut f) = (Vec::new(), Vec::new());
        for (pv, pf) in parts {
            let o = v.len() as i64;
            f.extend(pf.iter().map(|t| t.map(|i| i + o)));
            v.extend_from_slice(pv);
        }
        TriMesh::new(v, &f).unwrap().0
    }

    fn region_volume(fills: &LabelFills, fine: &[(u64, f64)], index: u16, h3: f64) -> f64 {
        (0..fine.len()).map(|c| fills.parts(c, fine[c].1).iter().filter(|p| p.0 == index).map(|p| p.1).sum::<f64>()).sum::<f64>() * h3
    }

    /// Boxes on the rays' grid (512 rays across the root) fill exactly: the regions' volumes
    /// are the shells' less their children's, whatever the order of the shells in the file.
    #[test]
    fn nested_boxes_give_exact_regions_numbered_by_depth_and_volume() {
        let outer = cuboid([0.0; 3], [1.0, 0.75, 0.5]);
        let big = cuboid([0.125, 0.125, 0.125], [0.5, 0.5, 0.375]);
        let small = cuboid([0.625, 0.25, 0.125], [0.875, 0.5, 0.25]);
        let core = cuboid([0.25, 0.25, 0.1875], [0.375, 0.375, 0.3125]);
        let want = [0.375 - 0.03515625 - 0.0078125, 0.03515625 - 0.001953125, 0.0078125, 0.001953125];
        for mesh in [join(&[outer.clone(), big.clone(), small.clone(), core.clone()]), join(&[core, small, outer, big])] {
            for level in [3u32, 5] {
                let k = 512 >> level;
                let (fine, fills, regions) = shell_fill(&mesh, [0.0; 3], 1.0, level, k, 0.0, 1e-3).unwrap();
                assert_eq!(regions.iter().map(|r| r.parent).collect::<Vec<_>>(), [None, Some(1), Some(1), Some(2)]);
                let h3 = (1.0 / (1u64 << level) as f64).powi(3);
                for (i, w) in want.iter().enumerate() {
                    assert!((region_volume(&fills, &fine, i as u16, h3) / w - 1.0).abs() < 1e-12, "level {level} region {}", i + 1);
                    assert!((fills.volumes[i] / w - 1.0).abs() < 1e-12);
                }
                let total: f64 = fine.iter().map(|e| e.1).sum::<f64>() * h3;
                let whole: f64 = mesh_fill(&join(&[cuboid([0.0; 3], [1.0, 0.75, 0.5])]), [0.0; 3], 1.0, level, k).iter().map(|e| e.1).sum::<f64>() * h3;
                assert!((total / whole - 1.0).abs() < 1e-12);
                // The core's z faces (3/16, 5/16) cut level-3 cells, not level-5 ones.
                assert_eq!(fills.mixed_cells.is_empty(), level == 5);
            }
        }
    }

    #[test]
    fn intersecting_and_inside_out_shells_are_refused() {
        let a = cuboid([0.0; 3], [0.5; 3]);
        let b = cuboid([0.25; 3], [0.625; 3]);
        match shell_fill(&join(&[a.clone(), b]), [0.0; 3], 1.0, 4, 32, 0.0, 1e-3) {
            Err(MeshError::ShellsIntersect { a: 0, b: 12, fraction, .. }) => assert!((fraction - 0.015625 / 0.052734375).abs() < 1e-9, "{fraction}"),
            other => panic!("expected ShellsIntersect, got {:?}", other.map(|_| ())),
        }
        let (v, mut f) = cuboid([0.125; 3], [0.25; 3]);
        f.iter_mut().for_each(|t| t.swap(1, 2));
        match shell_fill(&join(&[a.clone(), (v, f)]), [0.0; 3], 1.0, 4, 32, 0.0, 1e-3) {
            Err(MeshError::InsideOutShell { triangle: 12, .. }) => {}
            other => panic!("expected InsideOutShell, got {:?}", other.map(|_| ())),
        }
        // Two shells apart: two regions with no parent, the larger first.
        let c = cuboid([0.625; 3], [0.75; 3]);
        let (_, fills, regions) = shell_fill(&join(&[c, a]), [0.0; 3], 1.0, 4, 32, 0.0, 1e-3).unwrap();
        assert_eq!(regions.iter().map(|r| (r.first_triangle, r.parent)).collect::<Vec<_>>(), [(12, None), (0, None)]);
        assert!(fills.mixed_cells.is_empty());
    }
}
