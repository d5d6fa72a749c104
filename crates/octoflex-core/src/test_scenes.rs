//! Scenes shared by unit tests of several modules.

use crate::body::{Body, BodyParams, FillSource};
use crate::geometry::octree::RootCube;
use crate::geometry::voxels::VoxelGrid;
use crate::solver::cg::Preconditioner;
use crate::{Material, Simulation};
use std::sync::Arc;

/// A half-filled box at Nmax 4 (cells cut by the box faces, so coarse cells are partial),
/// fixed on `x ≤ 0.1` and on the y axis of every 37th node: fixed DOFs, one-axis
/// constraints and partial fills at once.
pub fn constrained_half_filled_box() -> (Arc<Body>, Simulation) {
    let p = BodyParams { max_level: 4, root: Some(RootCube { origin: [0.0; 3], size: 1.0 }), ..Default::default() };
    let body = Arc::new(Body::new(FillSource::Box { lo: [0.0, 0.03, 0.0], hi: [0.97, 0.6, 0.47] }, &p).unwrap());
    let mut sim = Simulation::new(body.clone(), Material::default()).unwrap();
    let fixed = sim.nodes_in_box([-1.0; 3], [0.1, 1.0, 1.0]);
    sim.fix_nodes(&fixed, [true; 3], [0.0; 3]).unwrap();
    let odd: Vec<usize> = (0..body.node_count()).filter(|i| i % 37 == 5).collect();
    sim.fix_nodes(&odd, [false, true, false], [0.0; 3]).unwrap();
    (body, sim)
}

/// `y = A x` for the SPD tridiagonal `A = tridiag(−1, d, −1)` (`d > 2`), a small system
/// for the CG tests.
pub fn tridiagonal(d: f64, x: &[f64], y: &mut [f64]) {
    let n = x.len();
    for i in 0..n {
        y[i] = d * x[i] - if i > 0 { x[i - 1] } else { 0.0 } - if i + 1 < n { x[i + 1] } else { 0.0 };
    }
}

/// Deterministic xorshift numbers in [-0.5, 0.5).
pub fn xorshift(seed: u64) -> impl FnMut() -> f64 {
    let mut s = seed | 1;
    move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    }
}

/// `B` is symmetric and positive on `x`, `y`: `|xᵀBy − yᵀBx| ≤ tol ‖x‖‖Bx‖` and `xᵀBx > 0`.
/// Returns `(Bx, By)` for further checks.
pub fn assert_symmetric_positive(pre: &mut dyn Preconditioner, x: &[f64], y: &[f64], tol: f64, what: &str) -> (Vec<f64>, Vec<f64>) {
    let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(p, q)| p * q).sum::<f64>();
    let (mut bx, mut by) = (vec![0.0; x.len()], vec![0.0; y.len()]);
    pre.apply(x, &mut bx);
    pre.apply(y, &mut by);
    let (xby, ybx, xbx) = (dot(x, &by), dot(y, &bx), dot(x, &bx));
    let scale = dot(x, x).sqrt() * dot(&bx, &bx).sqrt();
    assert!((xby - ybx).abs() <= tol * scale, "{what}: x'By = {xby:e}, y'Bx = {ybx:e}");
    assert!(xbx > 0.0, "{what}: x'Bx = {xbx:e}");
    (bx, by)
}

/// A deterministic blob of two labels in a 13 × 11 × 7 image.
pub fn labelled_blob() -> VoxelGrid {
    let dims = [13, 11, 7];
    let mut index = vec![0u16; 13 * 11 * 7];
    for i in 0..13 {
        for j in 0..11 {
            for k in 0..7 {
                let (x, y, z) = (i as f64 - 6.0, j as f64 - 5.0, k as f64 - 3.0);
                let r = (x * x / 30.0 + y * y / 20.0 + z * z / 8.0).sqrt();
                if r < 1.0 {
                    index[(i * 11 + j) * 7 + k] = if x > 2.0 && y > -1.0 { 2 } else { 1 };
                }
            }
        }
    }
    VoxelGrid::new(index, dims, [0.01, -0.02, 0.3], [0.003, 0.002, 0.005], vec![5, 4]).unwrap()
}
