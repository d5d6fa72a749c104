//! Grasping: a tool closes on the top of a cube resting on a floor, lifts it (the tool
//! carries the weight plus the inertia), releases it (the cube falls at g onto the floor);
//! the refusals; every law and adaptive leaves.

use octoflex_core::contact::{Motion, ShapeSpec};
use octoflex_core::*;
use std::sync::Arc;

const G: f64 = 9.81;
const DT: f64 = 0.01;

/// A 10 cm, 1 kg cube on a floor, with a box "jaws" tool resting 0.5 mm above its top face.
fn cube_under_jaws(law: Law, adaptive: bool) -> Simulation {
    let side = 0.1;
    let p = BodyParams { max_level: 3, root: Some(RootCube { origin: [0.0; 3], size: side }), ..Default::default() };
    let body = Arc::new(Body::new(FillSource::Box { lo: [0.0; 3], hi: [side; 3] }, &p).unwrap());
    // No mass damping: it would drag the lifted cube like air (α m v) and hide the weight.
    let mat = Material { young: 1e5, poisson: 0.3, density: 1000.0, rayleigh_mass: 0.0, rayleigh_stiffness: 0.01 };
    let mut sim = Simulation::new(body, mat).unwrap();
    sim.set_law(law);
    if adaptive {
        sim.set_adaptive(Some(AdaptParams { min_level: 2, max_level: 3, ..AdaptParams::for_body(3, side / 8.0) })).unwrap();
    }
    sim.set_gravity([0.0, 0.0, -G]).unwrap();
    sim.add_obstacle("floor", ShapeSpec::Plane { point: [0.0, 0.0, -1e-6], normal: [0.0, 0.0, 1.0] }, 0.3, Motion::Fixed).unwrap();
    sim.add_obstacle("jaws", ShapeSpec::Box { lo: [0.02, 0.02, 0.1005], hi: [0.08, 0.08, 0.12] }, 0.0, Motion::Driven).unwrap();
    sim
}

/// Centre of mass height (m) and vertical velocity (m/s).
fn com_z(sim: &Simulation) -> (f64, f64) {
    let m = sim.node_masses();
    let (u, v) = (sim.displacement(), sim.velocity());
    let total: f64 = m.iter().sum();
    let z = m.iter().enumerate().map(|(i, mi)| mi * (sim.node_position(i)[2] + u[3 * i + 2])).sum::<f64>() / total;
    let vz = m.iter().enumerate().map(|(i, mi)| mi * v[3 * i + 2]).sum::<f64>() / total;
    (z, vz)
}

/// The jaws' height over the lift: at rest, a half-cosine ramp of the speed to `speed`
/// over `ramp` s, then constant.
fn jaws_z(z0: f64, t: f64, speed: f64, ramp: f64) -> f64 {
    if t <= 0.0 {
        z0
    } else if t < ramp {
        // ∫ speed (1 − cos(π τ/ramp))/2 dτ
        z0 + speed * 0.5 * (t - ramp / std::f64::consts::PI * (std::f64::consts::PI * t / ramp).sin())
    } else {
        z0 + speed * (t - 0.5 * ramp)
    }
}

#[test]
fn grasped_cube_lifts_with_the_tool_and_falls_when_released() {
    let mut sim = cube_under_jaws(Law::Corotational, false);
    for _ in 0..40 {
        sim.step(DT).unwrap();
    }
    let weight = sim.total_mass() * G;
    assert!((sim.contact_report("floor").unwrap().force[2] / weight - 1.0).abs() < 0.01);
    let n = sim.grasp("jaws").unwrap();
    assert!(n >= 9, "{n} points grasped");
    assert_eq!(sim.grasped_points("jaws").unwrap(), n);
    let z0 = sim.obstacle("jaws").unwrap().pose.position[2];
    let (speed, ramp) = (0.05, 0.2);
    let t0 = sim.time();
    let (c0, _) = com_z(&sim);
    let mut lifted_at = None;
    let mut cruise = Vec::new();
    for k in 1..=60 {
        let t = sim.time() + DT - t0;
        sim.set_obstacle_pose("jaws", [0.05, 0.05, jaws_z(z0, t, speed, ramp)], None, None).unwrap();
        let (_, v_before) = com_z(&sim);
        sim.step(DT).unwrap();
        let (c, v) = com_z(&sim);
        let tool = sim.tool_force("jaws").unwrap();
        let rep = sim.contact_report("jaws").unwrap();
        assert_eq!(rep.grasped, n);
        assert!(sim.contact_outcome().unwrap().converged, "step {k}: contact not converged");
        let floor = sim.contact_report("floor").unwrap();
        if floor.points == 0 && lifted_at.is_none() {
            lifted_at = Some(k);
        }
        if lifted_at.is_some() {
            // Off the floor, the tool carries weight plus inertia: −F_tool = m (g + a_com).
            let a = (v - v_before) / DT;
            let expected = sim.total_mass() * (G + a);
            assert!((-tool[2] / expected - 1.0).abs() < 0.01, "step {k}: tool force {} N against m (g + a) = {expected} N", -tool[2]);
        }
        if t > ramp + 0.1 {
            let out = sim.contact_outcome().unwrap();
            cruise.push((-tool[2], v, c - c0, out.iterations as f64, out.cg_iterations as f64));
        }
    }
    let lifted_at = lifted_at.expect("the cube never left the floor");
    assert!(lifted_at < 20, "lifted off only at step {lifted_at}");
    // At constant tool speed the force is the weight and the cube rises at the tool's speed.
    let mean_f = cruise.iter().map(|r| r.0).sum::<f64>() / cruise.len() as f64;
    let mean_v = cruise.iter().map(|r| r.1).sum::<f64>() / cruise.len() as f64;
    let rise = cruise.last().unwrap().2;
    let (outer, cg) = (cruise.iter().map(|r| r.3).sum::<f64>() / cruise.len() as f64, cruise.iter().map(|r| r.4).sum::<f64>() / cruise.len() as f64);
    eprintln!("lift: {outer:.1} multiplier updates and {cg:.1} CG iterations per cruise step");
    let tool_rise = sim.obstacle("jaws").unwrap().pose.position[2] - z0;
    eprintln!("lift: {n} points grasped, off the floor at step {lifted_at}; cruise tool force {mean_f:.4} N (weight {weight:.4} N, {:+.2} %), com speed {mean_v:.4} m/s (tool {speed}), com rise {rise:.4} m (tool {tool_rise:.4} m)", 100.0 * (mean_f / weight - 1.0));
    assert!((mean_f / weight - 1.0).abs() < 0.03, "cruise tool force {mean_f} N against the weight {weight} N");
    assert!((mean_v / speed - 1.0).abs() < 0.03, "com speed {mean_v} against the tool's {speed}");
    assert!(rise > 0.8 * tool_rise, "com rose {rise} m, the tool {tool_rise} m");

    // Release: the jaws stop; the cube falls at g (no force on it but gravity) until it
    // touches the floor.
    assert_eq!(sim.release("jaws").unwrap(), n);
    assert_eq!(sim.release("jaws").unwrap(), 0, "releasing an open tool releases nothing");
    let (_, mut v_prev) = com_z(&sim);
    let mut touched = None;
    for k in 1..=40 {
        sim.step(DT).unwrap();
        let (_, v) = com_z(&sim);
        assert_eq!(sim.contact_report("jaws").unwrap().grasped, 0);
        if sim.contact_report("floor").unwrap().points > 0 {
            touched = Some(k);
            break;
        }
        let a = (v - v_prev) / DT;
        assert!((a / -G - 1.0).abs() < 0.01, "fall step {k}: com acceleration {a} m/s^2");
        assert!(sim.tool_force("jaws").unwrap()[2].abs() < 1e-9, "the released tool still pulls");
        v_prev = v;
    }
    let touched = touched.expect("the released cube never reached the floor");
    eprintln!("fall: touched the floor after {touched} steps");
    assert!(touched > 3);
}

#[test]
fn grasp_refusals_and_release_of_an_open_tool() {
    let mut sim = cube_under_jaws(Law::Linear, false);
    sim.add_obstacle("far", ShapeSpec::Sphere { center: [0.5, 0.5, 0.5], radius: 0.05 }, 0.0, Motion::Fixed).unwrap();
    let e = sim.grasp("far").unwrap_err();
    assert!(matches!(e, SimulationError::Contact(contact::ContactError::NothingToGrasp { .. })), "{e}");
    assert!(e.to_string().contains("no surface point within"), "{e}");
    assert_eq!(sim.grasped_points("far").unwrap(), 0);
    assert_eq!(sim.release("far").unwrap(), 0);
    assert!(sim.grasp("nobody").is_err() && sim.release("nobody").is_err());
    assert!(matches!(sim.grasp_within("jaws", -1.0), Err(SimulationError::Contact(contact::ContactError::GraspMargin { .. }))));
    // Within 0.4 mm of the jaws (0.5 mm above the top face): nothing; within a cell: the top.
    assert!(sim.grasp_within("jaws", 4e-4).is_err());
    let n = sim.grasp("jaws").unwrap();
    assert!(matches!(sim.grasp("jaws"), Err(SimulationError::Contact(contact::ContactError::AlreadyGrasping { points, .. })) if points == n));
    // Removing the tool drops its grasp; a new tool of the same name starts open.
    sim.remove_obstacle("jaws").unwrap();
    sim.add_obstacle("jaws", ShapeSpec::Box { lo: [0.02, 0.02, 0.1005], hi: [0.08, 0.08, 0.12] }, 0.0, Motion::Driven).unwrap();
    assert_eq!(sim.grasped_points("jaws").unwrap(), 0);
    sim.step(DT).unwrap();
}

/// A short lift with each law and with adaptive leaves: the cube rises with the jaws, the
/// constraints hold to the tolerance and the contact loop converges.
fn lift_smoke(law: Law, adaptive: bool, method: contact::Method) {
    let mut sim = cube_under_jaws(law, adaptive);
    sim.set_contact_params(contact::ContactParams { method, ..Default::default() }).unwrap();
    for _ in 0..20 {
        sim.step(DT).unwrap();
    }
    let n = sim.grasp("jaws").unwrap();
    let z0 = sim.obstacle("jaws").unwrap().pose.position[2];
    let (c0, _) = com_z(&sim);
    let t0 = sim.time();
    for _ in 0..25 {
        let t = sim.time() + DT - t0;
        sim.set_obstacle_pose("jaws", [0.05, 0.05, jaws_z(z0, t, 0.05, 0.1)], None, None).unwrap();
        sim.step(DT).unwrap();
        let out = sim.contact_outcome().unwrap();
        assert!(out.converged || method == contact::Method::Penalty, "{law:?} adaptive={adaptive}: contact loop not converged");
    }
    let (c, _) = com_z(&sim);
    let tool_rise = sim.obstacle("jaws").unwrap().pose.position[2] - z0;
    let rep = sim.contact_report("jaws").unwrap();
    assert_eq!(rep.grasped, n);
    assert_eq!(sim.contact_report("floor").unwrap().points, 0, "{law:?} adaptive={adaptive}: still on the floor");
    assert!(c - c0 > 0.5 * tool_rise, "{law:?} adaptive={adaptive}: com rose {} m, the tool {tool_rise} m", c - c0);
    let w = sim.total_mass() * G;
    assert!(-sim.tool_force("jaws").unwrap()[2] > 0.5 * w, "{law:?}: the tool does not carry the cube");
}

#[test]
fn grasp_lifts_with_the_linear_law() {
    lift_smoke(Law::Linear, false, contact::Method::AugmentedLagrangian);
}

#[test]
fn grasp_lifts_with_the_neo_hookean_law() {
    lift_smoke(Law::NeoHookean, false, contact::Method::AugmentedLagrangian);
}

#[test]
fn grasp_lifts_on_adaptive_leaves() {
    lift_smoke(Law::Corotational, true, contact::Method::AugmentedLagrangian);
}

/// The penalty comparison holds grasped points by springs `−ρ g`: it lifts the cube too.
#[test]
fn grasp_lifts_with_the_penalty_method() {
    lift_smoke(Law::Corotational, false, contact::Method::Penalty);
}

/// A turning tool turns what it holds: jaws turned 2° per step about the vertical through
/// their centre carry the grasped top face round with them (no gravity, no floor).
#[test]
fn grasped_points_follow_the_tool_rotation() {
    let mut sim = cube_under_jaws(Law::Corotational, false);
    sim.set_gravity([0.0; 3]).unwrap();
    sim.remove_obstacle("floor").unwrap();
    sim.grasp("jaws").unwrap();
    let c = sim.obstacle("jaws").unwrap().pose.position;
    // A point of the top face 2.5 cm from the axis (a surface vertex: on the 1/8 grid).
    let p = [0.075, 0.05, 0.1];
    let steps = 10;
    for k in 1..=steps {
        let a = (2.0 * k as f64).to_radians();
        let rot = [a.cos(), -a.sin(), 0.0, a.sin(), a.cos(), 0.0, 0.0, 0.0, 1.0];
        sim.set_obstacle_pose("jaws", c, Some(rot), None).unwrap();
        sim.step(DT).unwrap();
        assert!(sim.contact_outcome().unwrap().converged, "step {k}");
    }
    let a = (2.0 * steps as f64).to_radians();
    let expected = [0.05 + 0.025 * a.cos(), 0.05 + 0.025 * a.sin(), 0.1];
    let u = sim.probe(&[p]).unwrap()[0];
    let got = [p[0] + u[0], p[1] + u[1], p[2] + u[2]];
    let err = (0..3).map(|i| (got[i] - expected[i]).powi(2)).sum::<f64>().sqrt();
    let tol = sim.contact_outcome().unwrap().tolerance;
    eprintln!("rotation: top point {got:?}, carried rigidly {expected:?}: {err:.2e} m off (tolerance {tol:.2e} m)");
    assert!(err <= 2.0 * tol, "the grasped point is {err} m off its carried position");
    // The tool felt the torque of turning the cube's inertia: no net force (a pure turn).
    let f = sim.tool_force("jaws").unwrap();
    assert!(f[0].abs() < 0.05 && f[1].abs() < 0.05, "{f:?}");
}
