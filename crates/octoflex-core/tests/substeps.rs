//! Failed steps recover by substeps (issue 23): a step whose CG stops far above its
//! tolerance is retried as 2, 4, … substeps; the failed attempt leaves no trace; a step
//! that fails at every depth is an error and keeps the state.

use octoflex_core::*;
use std::sync::Arc;

fn bar(dt_stiff: bool) -> Simulation {
    let p = BodyParams { max_level: 4, root: Some(RootCube { origin: [0.0; 3], size: 1.0 }), ..Default::default() };
    let body = Arc::new(Body::new(FillSource::Box { lo: [0.0, 0.3, 0.3], hi: [1.0, 0.7, 0.7] }, &p).unwrap());
    let young = if dt_stiff { 1e7 } else { 1e4 };
    let mat = Material { young, poisson: 0.3, density: 1000.0, ..Default::default() };
    let mut sim = Simulation::new(body, mat).unwrap();
    sim.set_law(Law::Linear);
    let fixed = sim.nodes_in_box([-1.0; 3], [0.01, 1.0, 1.0]);
    sim.fix_nodes(&fixed, [true; 3], [0.0; 3]).unwrap();
    sim.set_gravity([0.0, 0.0, -9.81]).unwrap();
    // Jacobi-preconditioned CG with a small budget: enough when the mass dominates the
    // step operator (short steps), far too little when the stiffness does (long ones).
    sim.solver = SolverParams { basis: Basis::Jacobi, tolerance: 1e-6, max_iterations: 40, retry_residual: 1e-3, ..Default::default() };
    sim
}

fn bits(x: &[f64]) -> Vec<u64> {
    x.iter().map(|v| v.to_bits()).collect()
}

#[test]
fn a_step_at_its_cap_is_retried_in_substeps_that_equal_shorter_steps_bit_for_bit() {
    let dt = 0.05;
    let mut a = bar(true);
    let info = a.step(dt).unwrap();
    assert!(info.substeps > 1 && info.rejected >= 1, "the whole step should fail at 40 Jacobi iterations: {info:?}");
    assert!(info.relative_residual <= 1e-3, "every accepted substep is within retry_residual: {info:?}");
    assert_eq!(info.substeps, 1 << info.rejected, "one rejected attempt per depth tried");
    assert_eq!(a.time().to_bits(), dt.to_bits(), "the step ends at t + dt");
    // The same substeps taken as steps: the rejected attempts changed nothing.
    let mut b = bar(true);
    for _ in 0..info.substeps {
        let i = b.step(dt / info.substeps as f64).unwrap();
        assert_eq!((i.substeps, i.rejected), (1, 0));
    }
    assert_eq!(bits(a.displacement()), bits(b.displacement()));
    assert_eq!(bits(a.velocity()), bits(b.velocity()));
    // And short steps need no substeps.
    let mut c = bar(true);
    let short = c.step(dt / 64.0).unwrap();
    assert_eq!((short.substeps, short.rejected), (1, 0), "{short:?}");
}

#[test]
fn without_substeps_the_failed_step_is_an_error_that_keeps_the_state() {
    let mut a = bar(true);
    a.solver.max_substep_depth = 0;
    let (u, v) = (a.displacement().to_vec(), a.velocity().to_vec());
    match a.step(0.05) {
        Err(SimulationError::StepFailed { time, dt, substeps, reason }) => {
            assert_eq!((time, dt, substeps), (0.0, 0.05, 1));
            assert!(reason.contains("CG stopped at 40 iterations"), "{reason}");
        }
        other => panic!("expected StepFailed, got {other:?}"),
    }
    assert_eq!(bits(a.displacement()), bits(&u));
    assert_eq!(bits(a.velocity()), bits(&v));
    assert_eq!(a.time(), 0.0);
    let msg = SimulationError::StepFailed { time: 0.0, dt: 0.05, substeps: 1, reason: "x".into() }.to_string();
    assert!(msg.contains("reduce dt") && msg.contains("state kept"), "{msg}");
    // Strict mode reports the convergence failure as such.
    let mut s = bar(true);
    s.solver.strict = true;
    s.solver.max_substep_depth = 1;
    assert!(matches!(s.step(0.05), Err(SimulationError::StepNoConvergence { iterations: 40, .. })));
    assert_eq!(s.time(), 0.0);
}

#[test]
fn a_non_finite_step_fails_at_every_depth_and_names_the_time() {
    let mut a = bar(false);
    a.solver = SolverParams { basis: Basis::Multigrid, ..Default::default() };
    a.step(0.01).unwrap();
    let (u, v, t) = (a.displacement().to_vec(), a.velocity().to_vec(), a.time());
    a.add_force([0.9, 0.5, 0.5], [1e300, 0.0, 0.0]).unwrap();
    let e = a.step(0.01).unwrap_err();
    let SimulationError::StepFailed { time, substeps, ref reason, .. } = e else { panic!("{e:?}") };
    assert_eq!((time, substeps), (t, 16));
    assert!(reason.contains("non-finite"), "{reason}");
    assert_eq!(bits(a.displacement()), bits(&u));
    assert_eq!(bits(a.velocity()), bits(&v));
    assert_eq!(a.time(), t);
}

#[test]
fn substeps_follow_a_prescribed_motion_to_its_end() {
    let mut a = bar(true);
    let moved = a.nodes_in_box([0.99, -1.0, -1.0], [2.0, 2.0, 2.0]);
    a.fix_nodes(&moved, [true; 3], [0.0, 0.0, 0.02]).unwrap();
    let info = a.step(0.05).unwrap();
    assert!(info.substeps > 1, "{info:?}");
    let u = a.displacement();
    for &n in &moved {
        assert_eq!(u[3 * n + 2], 0.02, "a prescribed displacement is reached exactly at the end of the step");
    }
}

#[test]
fn a_restored_simulation_substeps_as_the_original_and_keeps_the_settings() {
    let mut a = bar(true);
    a.solver.max_substep_depth = 6;
    a.solver.retry_residual = 2e-3;
    a.step(0.01).unwrap();
    let mut b = Simulation::from_bytes(&a.to_bytes()).unwrap();
    assert_eq!((b.solver.max_substep_depth, b.solver.retry_residual, b.solver.max_inverted_fraction), (6, 2e-3, 0.01));
    for _ in 0..3 {
        let (ia, ib) = (a.step(0.05).unwrap(), b.step(0.05).unwrap());
        assert!(ia.substeps > 1);
        assert_eq!((ia.substeps, ia.rejected, ia.iterations), (ib.substeps, ib.rejected, ib.iterations));
    }
    assert_eq!(bits(a.displacement()), bits(b.displacement()));
}

#[test]
fn bad_substep_settings_are_refused() {
    let mut a = bar(false);
    for (depth, retry, inv) in [(13, 1e-3, 0.01), (4, 0.0, 0.01), (4, f64::NAN, 0.01), (4, 1e-3, -1.0), (4, 1e-3, f64::INFINITY)] {
        let p = SolverParams { max_substep_depth: depth, retry_residual: retry, max_inverted_fraction: inv, ..Default::default() };
        let e = a.set_solver(p).unwrap_err();
        assert!(matches!(e, SimulationError::SubstepParams { .. }), "{e:?}");
        assert!(e.to_string().contains("defaults are 4, 1e-2 and 0.01"));
    }
    a.set_solver(SolverParams { retry_residual: f64::INFINITY, ..Default::default() }).unwrap();
}

#[test]
fn neo_hookean_steps_that_invert_cells_beyond_the_limit_are_retried() {
    let run = |fraction: f64| {
        let mut sim = bar(false);
        sim.set_law(Law::NeoHookean);
        sim.set_gravity([0.0; 3]).unwrap();
        sim.solver = SolverParams { max_inverted_fraction: fraction, ..Default::default() };
        sim.add_force([0.95, 0.5, 0.5], [0.0, 0.0, -200.0]).unwrap();
        (0..3).map(|_| sim.step(0.02)).collect::<Vec<_>>()
    };
    // A point load of 200 N inverts a few cells under it by the second step: within the
    // default 1 %, the steps are taken whole.
    let loose = run(0.01);
    assert!(loose.iter().all(|r| matches!(r, Ok(i) if i.substeps == 1)), "{loose:?}");
    assert!(matches!(&loose[2], Ok(i) if i.inverted_cells > 0), "{loose:?}");
    // With no inverted cell allowed, that step is retried: in substeps, or refused naming
    // the inversions.
    let tight = run(1e-9);
    let retried = tight.iter().any(|r| match r {
        Ok(i) => i.rejected > 0,
        Err(SimulationError::StepFailed { reason, .. }) => reason.contains("cells inverted"),
        Err(_) => false,
    });
    assert!(retried, "{tight:?}");
}
