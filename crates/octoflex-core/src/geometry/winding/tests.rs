use super::*;
use crate::geometry::fill::mesh_fill;
use crate::geometry::mesh::uv_sphere;
use crate::geometry::octree::RootCube;

fn sphere() -> (Vec<[f64; 3]>, Vec<[i64; 3]>) {
    uv_sphere(0.5, 48, 24, [0.1, -0.2, 0.3])
}

#[test]
fn tree_matches_the_direct_sum() {
    let (v, f) = sphere();
    let (m, _) = soup(v, &f).unwrap();
    let t = WindingTree::new(&m);
    let mut worst: f64 = 0.0;
    for i in 0..400 {
        let s = i as f64;
        let q = [0.1 + 0.9 * (s * 0.37).sin(), -0.2 + 0.9 * (s * 0.61).cos(), 0.3 + 0.9 * (s * 0.83).sin()];
        worst = worst.max((t.winding(q) - t.winding_exact(q)).abs());
    }
    assert!(worst < 2e-2, "{worst}");
    let centre = t.winding([0.1, -0.2, 0.3]);
    assert!((centre - 1.0).abs() < 2e-2, "{centre}");
    assert!(t.winding([3.0, 0.0, 0.0]).abs() < 1e-3);
}

#[test]
fn closed_mesh_fill_equals_the_exact_fill() {
    let (v, f) = sphere();
    let (m, r) = soup(v.clone(), &f).unwrap();
    assert!(r.closed() && r.holes == 0 && r.components == 1 && !r.flipped);
    let (lo, hi) = m.bounding_box();
    let root = RootCube::around(lo, hi, 0.05);
    let exact = mesh_fill(&m, root.origin, root.size, 5, 8);
    let (wind, stats) = winding_fill(&m, root.origin, root.size, 5, Some(8));
    let ve: f64 = exact.iter().map(|e| e.1).sum();
    let vw: f64 = wind.iter().map(|e| e.1).sum();
    assert!((vw / ve - 1.0).abs() < 1e-9, "{vw} {ve}");
    assert_eq!(stats.hole_rays, 0);
}

#[test]
fn holes_are_bridged() {
    let (v, f) = sphere();
    let (closed, _) = soup(v.clone(), &f).unwrap();
    // Remove every 50th triangle: 2 % of the surface in small holes.
    let open: Vec<[i64; 3]> = f.iter().enumerate().filter(|(i, _)| i % 50 != 7).map(|(_, t)| *t).collect();
    let (m, r) = soup(v, &open).unwrap();
    assert!(r.boundary_edges > 0 && r.holes > 10, "{r:?}");
    let (lo, hi) = m.bounding_box();
    let root = RootCube::around(lo, hi, 0.05);
    let (wind, stats) = winding_fill(&m, root.origin, root.size, 5, None);
    let vw: f64 = wind.iter().map(|e| e.1).sum::<f64>() * (root.size / 32.0).powi(3);
    assert!((vw / closed.signed_volume() - 1.0).abs() < 5e-3, "{vw}");
    assert!(stats.hole_rays > 0);
}

#[test]
fn orientation_is_repaired_and_overlaps_are_united() {
    let (v, mut f) = sphere();
    for t in f.iter_mut().step_by(7) {
        t.swap(1, 2);
    }
    let (m, r) = soup(v.clone(), &f).unwrap();
    assert!(r.inconsistent_edges > 0 && r.reoriented_triangles == f.len().div_ceil(7), "{r:?}");
    let (m0, _) = soup(v.clone(), &sphere().1).unwrap();
    assert_eq!(m.triangles, m0.triangles);
    // Two overlapping spheres: the union, the doubly enclosed part reported.
    let (v2, f2) = uv_sphere(0.5, 48, 24, [0.6, -0.2, 0.3]);
    let nv = v.len() as i64;
    let mut vv = v;
    vv.extend(v2);
    let mut ff = sphere().1;
    ff.extend(f2.iter().map(|t| t.map(|i| i + nv)));
    let (m, r) = soup(vv, &ff).unwrap();
    assert_eq!(r.components, 2);
    let (lo, hi) = m.bounding_box();
    let root = RootCube::around(lo, hi, 0.05);
    let (wind, stats) = winding_fill(&m, root.origin, root.size, 5, None);
    let h3 = (root.size / 32.0).powi(3);
    let vw: f64 = wind.iter().map(|e| e.1).sum::<f64>() * h3;
    // Union of two unit-diameter balls 0.5 apart: 2 V - lens, lens = π (4r + d)(2r - d)² / 12.
    let ball = m0.signed_volume();
    let lens = std::f64::consts::PI * (2.0 + 0.5) * 0.25 / 12.0;
    let union = 2.0 * ball - lens * ball / (std::f64::consts::PI / 6.0);
    assert!((vw / union - 1.0).abs() < 5e-3, "{vw} {union}");
    assert!((stats.overlap_volume / (lens * ball / (std::f64::consts::PI / 6.0)) - 1.0).abs() < 2e-2);
}

#[test]
fn report_counts_components_and_degenerates() {
    let (v, f) = sphere();
    let mut ff = f.clone();
    ff.push([0, 0, 1]);
    let (_, r) = soup(v, &ff).unwrap();
    assert_eq!(r.dropped_degenerate, 1);
    assert!(matches!(soup(vec![[0.0; 3]], &[[0, 0, 0]]), Err(MeshError::TooFew { .. })));
    assert!(matches!(soup(vec![[0.0; 3], [1.0, 0.0, 0.0], [f64::NAN, 0.0, 0.0]], &[[0, 1, 2]]), Err(MeshError::NonFinite { vertex: 2, .. })));
}
