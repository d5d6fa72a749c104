//! Scenes shared by unit tests of several modules.

use crate::geometry::octree::{Body, BodyParams, FillSource, RootCube};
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
