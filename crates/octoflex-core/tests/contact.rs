//! Contact with rigid obstacles: a body at rest on a plane carries its weight, Hertz's
//! indentation law, no sticking to a receding tool, Coulomb friction on a slope, every law
//! and adaptive leaves.

use octoflex_core::contact::{Motion, ShapeSpec};
use octoflex_core::*;
use std::sync::Arc;

fn cube(side: f64, level: u32) -> Arc<Body> {
    let p = BodyParams { max_level: level, root: Some(RootCube { origin: [0.0; 3], size: side }), ..Default::default() };
    Arc::new(Body::new(FillSource::Box { lo: [0.0; 3], hi: [side; 3] }, &p).unwrap())
}

fn total_energy(sim: &Simulation) -> f64 {
    sim.energies().iter().sum()
}

/// A 10 cm cube (1 kg) dropped 1 mm onto a plane comes to rest carrying its weight.
fn drop_on_plane(law: Law, adaptive: bool) -> (f64, f64, f64, Vec<f64>, f64) {
    let body = cube(0.1, 3);
    let mat = Material { young: 2e4, poisson: 0.3, density: 1000.0, rayleigh_mass: 2.0, rayleigh_stiffness: 0.01 };
    let mut sim = Simulation::new(body, mat).unwrap();
    sim.set_law(law);
    if adaptive {
        sim.set_adaptive(Some(AdaptParams { min_level: 2, max_level: 3, ..AdaptParams::for_body(3, 0.1 / 8.0) })).unwrap();
    }
    sim.set_gravity([0.0, 0.0, -9.81]).unwrap();
    sim.add_obstacle("floor", ShapeSpec::Plane { point: [0.0, 0.0, -0.001], normal: [0.0, 0.0, 1.0] }, 0.3, Motion::Fixed).unwrap();
    let mut energies = Vec::new();
    let mut touched = None;
    for k in 0..150 {
        sim.step(0.01).unwrap();
        let r = sim.contact_report("floor").unwrap();
        if r.points > 0 && touched.is_none() {
            touched = Some(k);
        }
        if touched.is_some() {
            energies.push(total_energy(&sim));
        }
    }
    let r = sim.contact_report("floor").unwrap();
    let weight = sim.total_mass() * 9.81;
    let tol = sim.contact_outcome().unwrap().tolerance;
    (r.force[2] / weight - 1.0, r.max_penetration, tol, energies, (r.force[0].hypot(r.force[1])) / weight)
}

fn check_rest(law: Law, adaptive: bool) {
    let (force_err, pen, tol, energies, tangential) = drop_on_plane(law, adaptive);
    assert!(force_err.abs() < 0.01, "{law:?} adaptive={adaptive}: normal force off the weight by {:.3} %", 100.0 * force_err);
    assert!(pen <= tol, "{law:?}: penetration {pen:e} > tolerance {tol:e}");
    assert!(tangential < 1e-3, "{law:?}: tangential force {tangential:e} of the weight at rest");
    // Energy does not grow after the impact (up to the contact tolerance's work).
    let e0 = energies[0];
    let slack = 1e-3 * e0.abs().max(1e-6);
    for (k, w) in energies.windows(2).enumerate() {
        assert!(w[1] <= w[0] + slack, "{law:?}: energy grew from {} to {} at step {k} after the impact", w[0], w[1]);
    }
}

#[test]
fn dropped_cube_rests_on_the_plane_linear() {
    check_rest(Law::Linear, false);
}

#[test]
fn dropped_cube_rests_on_the_plane_corotational() {
    check_rest(Law::Corotational, false);
}

#[test]
fn dropped_cube_rests_on_the_plane_neo_hookean() {
    check_rest(Law::NeoHookean, false);
}

#[test]
fn dropped_cube_rests_on_the_plane_adaptive() {
    check_rest(Law::Corotational, true);
}

/// Hertz: a rigid sphere of radius R pressed by d into an elastic block (quarter model with
/// symmetry planes x = 0 and y = 0, the base on rollers) gives F = (4/3) E/(1 − ν²) √R d^{3/2}
/// while the contact radius √(R d) spans several cells and stays small against the block.
fn hertz(level: u32, coarse: u32, fine_box: f64, depths: &[f64]) -> Vec<(f64, f64, f64)> {
    let body = cube(1.0, level);
    let (e, nu) = (1e5, 0.3);
    let mut sim = Simulation::new(body, Material { young: e, poisson: nu, density: 1000.0, ..Default::default() }).unwrap();
    sim.set_law(Law::Linear);
    sim.set_solver(SolverParams { tolerance: 1e-8, ..Default::default() }).unwrap();
    if coarse < level {
        // Adaptive leaves: the finest level only around the contact, coarse far away (the
        // block is large against the contact radius without 8^level cells).
        let h = 1.0 / (1u32 << level) as f64;
        sim.set_adaptive(Some(AdaptParams { min_level: coarse, max_level: level, interval: 0, fixed_level: Some(coarse), ..AdaptParams::for_body(level, h) })).unwrap();
        // Graded: each coarser level over twice the size (the finer regions forced last).
        for l in coarse + 1..=level {
            let b = fine_box * (1 << (level - l)) as f64;
            sim.force_level([-1.0, -1.0, 1.0 - b], [b, b, 2.0], l).unwrap();
        }
    }
    let t = 1e-9;
    sim.fix_box([-1.0; 3], [t, 2.0, 2.0], [true, false, false], [0.0; 3], false).unwrap();
    sim.fix_box([-1.0; 3], [2.0, t, 2.0], [false, true, false], [0.0; 3], false).unwrap();
    sim.fix_box([-1.0; 3], [2.0, 2.0, t], [false, false, true], [0.0; 3], false).unwrap();
    let r = 2.0;
    sim.add_obstacle("ball", ShapeSpec::Sphere { center: [0.0, 0.0, 1.0 + r + 0.001], radius: r }, 0.0, Motion::Fixed).unwrap();
    let mut out = Vec::new();
    for &d in depths {
        sim.set_obstacle_pose("ball", [0.0, 0.0, 1.0 + r - d], None, None).unwrap();
        sim.solve_static().unwrap();
        let rep = sim.contact_report("ball").unwrap();
        let f = -4.0 * rep.force[2];
        let hertz = 4.0 / 3.0 * e / (1.0 - nu * nu) * r.sqrt() * d.powf(1.5);
        assert!(rep.max_penetration <= sim.contact_outcome().unwrap().tolerance, "penetration {:e}", rep.max_penetration);
        out.push((d, f, hertz));
    }
    out
}

#[test]
fn hertz_indentation_within_ten_percent() {
    let h = 1.0 / 128.0;
    // Contact radius 9 to 11 cells of Nmax 7 (graded adaptive leaves: 8^7 uniform cells
    // would not fit a test), at most 0.09 of the block.
    let rows = hertz(7, 3, 0.08, &[0.3 * h, 0.4 * h, 0.5 * h]);
    for (d, f, hz) in &rows {
        eprintln!("hertz d = {d:.4e} m, a = {:.3} cells: F = {f:.4e} N, Hertz {hz:.4e} N ({:+.2} %)", (2.0 * d).sqrt() / h, 100.0 * (f / hz - 1.0));
    }
    for (d, f, hz) in rows {
        assert!((f / hz - 1.0).abs() < 0.10, "d = {d:e}: F = {f:e} against Hertz {hz:e}");
    }
}

/// Coulomb friction on a slope (gravity tilted by θ, tan θ = 0.3): μ = 0.5 holds the cube,
/// μ = 0.1 lets it slide with acceleration g (sin θ − μ cos θ).
fn slope(mu: f64) -> (f64, f64) {
    let body = cube(0.1, 3);
    let mat = Material { young: 5e4, poisson: 0.3, density: 1000.0, rayleigh_mass: 0.0, rayleigh_stiffness: 0.005 };
    let mut sim = Simulation::new(body, mat).unwrap();
    sim.set_law(Law::Corotational);
    let theta = 0.3f64.atan();
    let g = 9.81;
    sim.add_obstacle("slope", ShapeSpec::Plane { point: [0.0, 0.0, -1e-6], normal: [0.0, 0.0, 1.0] }, mu, Motion::Fixed).unwrap();
    // Settle on the plane under the normal component first.
    sim.set_gravity([0.0, 0.0, -g * theta.cos()]).unwrap();
    for _ in range(0, 30) {
        sim.step(0.01).unwrap();
    }
    sim.set_gravity([g * theta.sin(), 0.0, -g * theta.cos()]).unwrap();
    let mean_vx = |sim: &Simulation| {
        let m = sim.node_masses();
        let v = sim.velocity();
        m.iter().enumerate().map(|(i, mi)| mi * v[3 * i]).sum::<f64>() / m.iter().sum::<f64>()
    };
    let v0 = mean_vx(&sim);
    let steps = 30;
    for _ in 0..steps {
        sim.step(0.01).unwrap();
    }
    let t = steps as f64 * 0.01;
    ((mean_vx(&sim) - v0) / t, g * (theta.sin() - mu * theta.cos()))
}

fn range(a: usize, b: usize) -> std::ops::Range<usize> {
    a..b
}

#[test]
fn static_friction_holds_on_a_slope() {
    let (a, _) = slope(0.5);
    assert!(a.abs() < 0.02, "the cube slid with mean acceleration {a} m/s^2 at mu = 0.5 > tan(theta) = 0.3");
}

#[test]
fn sliding_friction_dissipates_at_the_coulomb_rate() {
    let (a, expected) = slope(0.1);
    eprintln!("sliding: acceleration {a:.4} m/s^2, Coulomb {expected:.4}");
    assert!((a / expected - 1.0).abs() < 0.1, "acceleration {a} against g (sin - mu cos) = {expected}");
}
