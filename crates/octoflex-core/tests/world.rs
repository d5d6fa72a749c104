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
    for k in 0..150 {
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
