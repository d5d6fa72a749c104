//! The haptic model with a held grasp: the grasped points' equality rows in the compliance
//! model predict the next full step's tool force for a small tool move; the model without
//! them (the grasp's force frozen at the step's) does not.

use octoflex_core::contact::{Motion, ShapeSpec};
use octoflex_core::*;
use std::sync::Arc;

const DT: f64 = 0.01;

fn norm(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

fn diff(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// A 10 cm body fixed at its base, its top held by box `jaws` that pulled it up 2 mm and
/// hold it there until it is at rest.
fn held(source: FillSource, law: Law, jaws: ([f64; 3], [f64; 3])) -> (Simulation, [f64; 3]) {
    let p = BodyParams { max_level: 3, root: Some(RootCube { origin: [0.0; 3], size: 0.1 }), ..Default::default() };
    let body = Arc::new(Body::new(source, &p).unwrap());
    let mat = Material { young: 1e5, poisson: 0.3, density: 1000.0, rayleigh_mass: 1.0, rayleigh_stiffness: 0.01 };
    let mut sim = Simulation::new(body, mat).unwrap();
    sim.set_law(law);
    sim.solver.tolerance = 1e-6;
    sim.set_gravity([0.0, 0.0, -9.81]).unwrap();
    sim.fix_box([-1.0; 3], [1.0, 1.0, 1e-3], [true; 3], [0.0; 3], false).unwrap();
    sim.add_obstacle("jaws", ShapeSpec::Box { lo: jaws.0, hi: jaws.1 }, 0.0, Motion::Driven).unwrap();
    let n = sim.grasp("jaws").unwrap();
    assert!(n >= 9, "{n} points grasped");
    let c = sim.obstacle("jaws").unwrap().pose.position;
    let mut x = c;
    for k in 0..60 {
        if k < 10 {
            x[2] += 2e-4;
        }
        // The model of the last step only (each costs 3 CG per grasped point).
        sim.set_haptics(k == 59);
        sim.set_obstacle_pose("jaws", x, None, None).unwrap();
        sim.step(DT).unwrap();
    }
    (sim, x)
}

/// The model's force for three 0.2 mm moves of the held tool against the next full step's:
/// the largest error (relative to the force) with the grasp rows and without them.
fn errors(held: &Simulation, x: [f64; 3], what: &str) -> (f64, f64) {
    let saved = held.to_bytes();
    let (mut worst, mut worst_frozen) = (0.0f64, f64::INFINITY);
    for (dir, d) in [("up", [0.0, 0.0, 2e-4]), ("down", [0.0, 0.0, -2e-4]), ("sideways", [2e-4, 0.0, 0.0])] {
        // Each move from the same held state (a saved state continues bit for bit).
        let mut sim = Simulation::from_bytes(&saved).unwrap();
        let model = sim.haptic_model("jaws").unwrap();
        assert_eq!(model.points(), 0, "the jaws only hold: no contact rows of their own");
        let f0 = sim.tool_force("jaws").unwrap();
        let at_rest = model.force(x);
        let moved = [x[0] + d[0], x[1] + d[1], x[2] + d[2]];
        let with_rows = model.force(moved);
        let frozen = model.without_grasp().force(moved);
        sim.set_obstacle_pose("jaws", moved, None, None).unwrap();
        sim.step(DT).unwrap();
        let full = sim.tool_force("jaws").unwrap();
        let err = norm(diff(with_rows, full)) / norm(full);
        let err_frozen = norm(diff(frozen, full)) / norm(full);
        let change = norm(diff(full, f0));
        eprintln!(
            "{what} {dir} 0.2 mm ({} grasped points, {} rows): step force {f0:.4?} N, next step {full:.4?} N; model {with_rows:.4?} N: error {:.2} % of the force ({:.1} % of its change); without grasp rows {frozen:.4?} N: {:.2} % ({:.0} % of the change); model at δ = 0 off by {:.2} %",
            model.grasped(),
            3 * model.grasped(),
            100.0 * err,
            100.0 * norm(diff(with_rows, full)) / change,
            100.0 * err_frozen,
            100.0 * norm(diff(frozen, full)) / change,
            100.0 * norm(diff(at_rest, f0)) / norm(f0),
        );
        assert!(norm(diff(at_rest, f0)) < 5e-3 * norm(f0), "{what}: at the step's pose the model gives back the step's force");
        worst = worst.max(err);
        worst_frozen = worst_frozen.min(err_frozen);
    }
    (worst, worst_frozen)
}

#[test]
fn grasp_rows_make_the_haptic_force_follow_the_next_step() {
    for law in [Law::Linear, Law::Corotational] {
        let (sim, x) = held(FillSource::Box { lo: [0.0; 3], hi: [0.1; 3] }, law, ([0.02, 0.02, 0.1005], [0.08, 0.08, 0.12]));
        let (err, frozen) = errors(&sim, x, &format!("cube {law:?}"));
        assert!(err < 0.03, "{law:?}: the model with grasp rows is {:.2} % off the next step", 100.0 * err);
        assert!(frozen > 3.0 * err, "{law:?}: the grasp rows should matter ({frozen} against {err})");
    }
}

/// A ball whose surface is finer than the cells: more grasped points than their cells'
/// nodes have DOFs, so `W_bb` is singular and the model takes its pseudo-inverse.
#[test]
fn a_grasp_finer_than_the_cells_is_modelled_too() {
    let (v, t) = uv_sphere(0.05, 40, 20, [0.05, 0.05, 0.05]);
    let (m, r) = TriMesh::new(v, &t).unwrap();
    let (sim, x) = held(FillSource::Mesh(m, r), Law::Corotational, ([0.035, 0.035, 0.1005], [0.065, 0.065, 0.12]));
    let (err, frozen) = errors(&sim, x, "ball");
    assert!(sim.haptic_model("jaws").unwrap().grasped() > 100);
    assert!(err < 0.03, "the model with grasp rows is {:.2} % off the next step", 100.0 * err);
    assert!(frozen > 3.0 * err, "the grasp rows should matter ({frozen} against {err})");
}
