//! Two bodies in one world: a small cube stacked on a larger one on a floor comes to rest
//! without passing through, the floor carries both weights and the lower cube the upper
//! one's; bodies that start overlapping are refused.

use octoflex_core::contact::{Motion, ShapeSpec};
use octoflex_core::*;
use std::sync::Arc;

fn cube(lo: [f64; 3], side: f64, level: u32) -> Arc<Body> {
    let p = BodyParams { max_level: level, root: Some(RootCube { origin: lo, size: side }), ..Default::default() };
    Arc::new(Body::new(FillSource::Box { lo, hi: [lo[0] + side, lo[1] + side, lo[2] + side] }, &p).unwrap())
}

fn material() -> Material {
    Material { young: 2e4, poisson: 0.3, density: 1000.0, rayleigh_mass: 2.0, rayleigh_stiffness: 0.01 }
}

fn body(lo: [f64; 3], side: f64, level: u32, law: Law) -> Simulation {
    let mut sim = Simulation::new(cube(lo, side, level), material()).unwrap();
    sim.set_law(law);
    sim.set_gravity([0.0, 0.0, -9.81]).unwrap();
    sim
}

/// A 10 cm cube on a floor 1 mm below it, a 6 cm cube 1 mm above its top (off centre, on
/// another lattice).
fn stack(law: Law) -> World {
    let mut w = World::new();
    w.add_body(body([0.0; 3], 0.1, 3, law)).unwrap();
    w.add_body(body([0.025, 0.015, 0.101], 0.06, 3, law)).unwrap();
    w.add_obstacle("floor", ShapeSpec::Plane { point: [0.0, 0.0, -0.001], normal: [0.0, 0.0, 1.0] }, 0.3, Motion::Fixed).unwrap();
    w
}

fn check_stack(law: Law) {
    let mut w = stack(law);
    let g = 9.81;
    let (ma, mb) = (w.bodies()[0].total_mass(), w.bodies()[1].total_mass());
    let mut energies = Vec::new();
    let mut worst: f64 = 0.0;
    let mut unconverged = 0;
    for _ in 0..150 {
        let info = w.step(0.01).unwrap();
        let p = &info.pairs[0];
        worst = worst.max(p.max_penetration);
        unconverged += usize::from(!info.converged);
        if p.points > 0 {
            energies.push(w.energy());
        }
    }
    assert!(unconverged <= 3, "{law:?}: {unconverged} steps stopped before the contact converged");
    let floor = w.bodies()[0].contact_report("floor").unwrap();
    assert!((floor.force[2] / ((ma + mb) * g) - 1.0).abs() < 0.01, "{law:?}: floor force {} vs the weights {}", floor.force[2], (ma + mb) * g);
    assert_eq!(w.bodies()[1].contact_report("floor").unwrap().points, 0);
    // The lower cube pushes the upper one up with its weight; the upper presses it down.
    let on_top = w.pair_report(1, 0).unwrap();
    assert!((on_top.force[2] / (mb * g) - 1.0).abs() < 0.02, "{law:?}: contact force {} vs the upper weight {}", on_top.force[2], mb * g);
    assert_eq!(w.pair_report(0, 1).unwrap().force[2], -on_top.force[2]);
    // Frictionless: what is left sideways comes from the faceted normals' tilt.
    let side = on_top.force[0].hypot(on_top.force[1]) / (mb * g);
    assert!(side < 1e-2, "{law:?}: sideways contact force {side:e} of the upper weight");
    // Energy does not grow after the impact (up to the tolerance's work).
    let slack = 1e-3 * energies[0].abs().max(1e-6);
    for (k, e) in energies.windows(2).enumerate() {
        assert!(e[1] <= e[0] + slack, "{law:?}: energy grew from {} to {} at step {k} after the impact", e[0], e[1]);
    }
    eprintln!("{law:?}: worst overlap {worst:e} m, floor {:.5} x weights, contact {:.5} x upper weight, sideways {side:.2e}", floor.force[2] / ((ma + mb) * g), on_top.force[2] / (mb * g));
}

#[test]
fn stacked_cubes_rest_without_passing_through_linear() {
    check_stack(Law::Linear);
}

#[test]
fn stacked_cubes_rest_without_passing_through_corotational() {
    check_stack(Law::Corotational);
}

#[test]
fn overlapping_bodies_and_bad_inputs_are_refused() {
    let mut w = World::new();
    w.add_body(body([0.0; 3], 0.1, 3, Law::Linear)).unwrap();
    let e = w.add_body(body([0.05, 0.05, 0.05], 0.1, 3, Law::Linear)).unwrap_err();
    assert!(matches!(e, WorldError::StartsInside { a: 1, b: 0, .. }), "{e}");
    assert!(e.to_string().contains("move the bodies apart"), "{e}");
    assert_eq!(w.bodies().len(), 1);
    // Touching (within the tolerance) is fine.
    w.add_body(body([0.0, 0.0, 0.1], 0.1, 3, Law::Linear)).unwrap();
    let mut late = body([0.3, 0.0, 0.0], 0.1, 3, Law::Linear);
    late.step(0.01).unwrap();
    assert!(matches!(w.add_body(late), Err(WorldError::Time { index: 2, .. })));
    assert!(matches!(w.body(5), Err(WorldError::NoBody { index: 5, count: 2 })));
    assert!(w.step(-1.0).is_err());
    w.contact.params.stiffness_factor = 0.0;
    assert!(matches!(w.step(0.01), Err(WorldError::Params(_))));
}

/// A 4 cm block resting on a 20 cm cube held at its base, under gravity tilted by `theta`
/// from −z towards +x (the incline tilted instead of the bodies), the pair's Coulomb
/// coefficient `mu`.
fn incline(theta: f64, mu: f64) -> World {
    let mut lower = Simulation::new(cube([0.0; 3], 0.2, 3), Material { young: 1e5, ..material() }).unwrap();
    // Mass damping brakes a sliding block; a holding one it settles.
    let rayleigh_mass = if mu > theta.tan() { 5.0 } else { 0.0 };
    let block = Material { young: 5e4, poisson: 0.3, density: 1000.0, rayleigh_mass, rayleigh_stiffness: 0.005 };
    let mut upper = Simulation::new(cube([0.02, 0.08, 0.20005], 0.04, 2), block).unwrap();
    // Gravity on the block only: the incline is a support (under its own tilted weight the
    // cube, held at its base, would sway by millimetres and carry the block with it).
    upper.set_gravity([9.81 * theta.sin(), 0.0, -9.81 * theta.cos()]).unwrap();
    for s in [&mut lower, &mut upper] {
        s.set_law(Law::Corotational);
    }
    lower.fix_box([-1.0; 3], [1.0, 1.0, 0.001], [true; 3], [0.0; 3], false).unwrap();
    let mut w = World::new();
    w.add_body(lower).unwrap();
    w.add_body(upper).unwrap();
    w.contact.params.friction = mu;
    w
}

fn centroid_x(sim: &Simulation) -> f64 {
    let s = sim.deformed_surface();
    s.iter().map(|p| p[0]).sum::<f64>() / s.len() as f64
}

/// Runs the incline for 0.3 s in steps of 5 ms; returns the block's centroid x at each
/// step's end (t = 5 ms, 10 ms, ...) and the world.
fn run_incline(theta: f64, mu: f64) -> (Vec<f64>, World) {
    let mut w = incline(theta, mu);
    let mut xs = Vec::new();
    let mut unconverged = 0;
    for _ in 0..60 {
        let info = w.step(0.005).unwrap();
        unconverged += usize::from(!info.converged);
        assert!(info.pairs[0].max_penetration <= info.tolerance, "mu {mu}: overlap {:e} above the tolerance {:e}", info.pairs[0].max_penetration, info.tolerance);
        xs.push(centroid_x(&w.bodies()[1]));
    }
    assert!(unconverged <= 3, "mu {mu}: {unconverged} steps stopped before the contact converged");
    (xs, w)
}

/// The second derivative of the least-squares parabola through `(t_k, x_k)`.
fn fitted_acceleration(ts: &[f64], xs: &[f64]) -> f64 {
    // x = c0 + c1 s + c2 s², s = t − mean(t) for conditioning.
    let tm = ts.iter().sum::<f64>() / ts.len() as f64;
    let a = nalgebra::DMatrix::from_fn(ts.len(), 3, |i, j| (ts[i] - tm).powi(j as i32));
    let c = a.svd(true, true).solve(&nalgebra::DVector::from_column_slice(xs), 1e-12).unwrap();
    2.0 * c[2]
}

#[test]
fn block_on_an_incline_holds_above_tan_theta_and_slides_below_it() {
    let (theta, g) = (0.35f64, 9.81);
    // μ = 0.6 > tan θ = 0.365: it holds, the pair carrying the whole weight.
    let (xs, w) = run_incline(theta, 0.6);
    let m = w.bodies()[1].total_mass();
    let on_block = w.pair_report(1, 0).unwrap();
    let weight = [-m * g * theta.sin(), 0.0, m * g * theta.cos()];
    for c in [0, 2] {
        assert!((on_block.force[c] / weight[c] - 1.0).abs() < 0.02, "holding: force {:?} on the block vs minus its weight {weight:?}", on_block.force);
    }
    let creep = xs[59] - xs[19];
    assert!(creep.abs() < 2e-4, "holding: the block moved {creep:e} m down the incline between t = 0.1 s and 0.3 s");
    assert!(on_block.sticking * 2 > on_block.points, "holding: {} of {} points stick", on_block.sticking, on_block.points);
    let on_lower = w.pair_report(0, 1).unwrap();
    assert_eq!(on_lower.force, on_block.force.map(|f| -f));
    eprintln!("mu 0.6: holds, moved {creep:.2e} m in 0.2 s, force / weight {:.4} (x) {:.4} (z), {} of {} points stick", on_block.force[0] / weight[0], on_block.force[2] / weight[2], on_block.sticking, on_block.points);
    // μ = 0.15 < tan θ: it slides at g (sin θ − μ cos θ).
    let mu = 0.15;
    let (xs, w) = run_incline(theta, mu);
    let ts: Vec<f64> = (1..=60).map(|k| 0.005 * k as f64).collect();
    let a = fitted_acceleration(&ts[10..], &xs[10..]);
    let theory = g * (theta.sin() - mu * theta.cos());
    let on_block = w.pair_report(1, 0).unwrap();
    let (normal, tangential) = (on_block.force[2], on_block.force[0]);
    eprintln!("mu {mu}: slides at {a:.4} m/s^2 (theory {theory:.4}), friction / normal force {:.4}, normal force / (m g cos θ) {:.4}, {} of {} points stick",
        -tangential / normal, normal / (m * g * theta.cos()), on_block.sticking, on_block.points);
    assert!((a / theory - 1.0).abs() < 0.1, "sliding: acceleration {a} vs g (sin θ − μ cos θ) = {theory}");
    assert!((-tangential / normal / mu - 1.0).abs() < 0.05, "sliding: friction {tangential} vs μ × normal {normal}");
    // The force reported is the one that moved the block: m a = m g sin θ + F_x.
    let from_force = g * theta.sin() + tangential / m;
    assert!((from_force / a - 1.0).abs() < 0.1, "sliding: g sin θ + F_x / m = {from_force} vs the block's acceleration {a}");
}
