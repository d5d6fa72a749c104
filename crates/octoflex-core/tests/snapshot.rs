//! Save and restore (issue 7): a restored simulation continues bit for bit; damaged
//! files are refused.

use octoflex_core::*;
use std::sync::Arc;

fn scene(basis: Basis) -> Simulation {
    let p = BodyParams { max_level: 4, root: Some(RootCube { origin: [0.0; 3], size: 1.0 }), ..Default::default() };
    let body = Arc::new(Body::new(FillSource::Box { lo: [0.0, 0.1, 0.2], hi: [0.93, 0.6, 0.55] }, &p).unwrap());
    let mat = Material { poisson: 0.4, rayleigh_stiffness: 0.01, rayleigh_mass: 0.3, ..Default::default() };
    let mut sim = Simulation::new(body, mat).unwrap();
    let fixed = sim.nodes_in_box([-1.0; 3], [0.1, 1.0, 1.0]);
    sim.fix_nodes(&fixed, [true; 3], [0.0; 3]).unwrap();
    sim.set_gravity([0.0, 0.0, -9.81]).unwrap();
    sim.add_force([0.9, 0.3, 0.5], [0.0, 3.0, -5.0]).unwrap();
    let s = sim.add_spring([0.8, 0.5, 0.5], [0.85, 0.55, 0.7], 3e3).unwrap();
    let gone = sim.add_spring([0.5, 0.5, 0.5], [0.5, 0.5, 0.5], 1e3).unwrap();
    sim.remove_spring(gone).unwrap();
    sim.set_spring_target(s, [0.9, 0.6, 0.75]).unwrap();
    sim.solver = SolverParams { basis, tolerance: 1e-3, max_iterations: 50, ..Default::default() };
    sim
}

#[test]
fn restored_simulation_continues_bit_for_bit() {
    // (The corotational law on the corotated multigrid with a low local smoothing
    // threshold, so that some nodes get the local step: the threshold is part of the state.)
    for (basis, law, strain) in [(Basis::Multigrid, Law::Linear, None), (Basis::Jacobi, Law::Linear, None), (Basis::Hierarchical, Law::Linear, None), (Basis::Multigrid, Law::Corotational, Some(2e-4))] {
        let mut a = scene(basis);
        a.set_law(law);
        if let Some(t) = strain {
            a.multigrid.local_smoothing_strain = t;
        }
        for _ in 0..7 {
            a.step(0.01).unwrap();
        }
        let bytes = a.to_bytes();
        let mut b = Simulation::from_bytes(&bytes).unwrap();
        assert_eq!(b.to_bytes(), bytes, "{basis:?}: a restored state saves to the same bytes");
        assert_eq!(b.law(), law);
        assert_eq!(b.multigrid.local_smoothing_strain.to_bits(), a.multigrid.local_smoothing_strain.to_bits());
        assert_eq!(b.warm_start_history().len(), 2, "the CG start's history is part of the state");
        assert_eq!(b.solver.warm_start_history, 2);
        assert!(b.warm_start_history().iter().zip(a.warm_start_history()).all(|(x, y)| x == y));
        for k in 0..10 {
            let ia = a.step(0.01).unwrap();
            let ib = b.step(0.01).unwrap();
            assert_eq!(ia.iterations, ib.iterations, "{basis:?} step {k}");
            assert!(a.displacement().iter().zip(b.displacement()).all(|(x, y)| x.to_bits() == y.to_bits()), "{basis:?} step {k}: u differs");
            assert!(a.velocity().iter().zip(b.velocity()).all(|(x, y)| x.to_bits() == y.to_bits()), "{basis:?} step {k}: v differs");
        }
        assert_eq!(a.time().to_bits(), b.time().to_bits());
        // Spring ids survive: the removed one stays removed, the live one moves.
        assert!(b.set_spring_target(1, [0.0; 3]).is_err());
        b.set_spring_target(0, [0.9, 0.6, 0.8]).unwrap();
    }
}

#[test]
fn damaged_state_files_are_refused_with_the_reason() {
    let sim = scene(Basis::Multigrid);
    let bytes = sim.to_bytes();
    let err = |b: &[u8]| Simulation::from_bytes(b).err().expect("refused");
    assert_eq!(err(b"hello world, not a state"), SnapshotError::NotASnapshot);
    assert_eq!(err(&[]), SnapshotError::NotASnapshot);
    for cut in [9, 20, 100, bytes.len() / 2, bytes.len() - 1] {
        assert!(matches!(err(&bytes[..cut]), SnapshotError::Truncated { .. }), "cut at {cut}: {:?}", err(&bytes[..cut]));
    }
    for at in [20, 40, bytes.len() / 3, bytes.len() - 9] {
        let mut bad = bytes.clone();
        bad[at] ^= 0x10;
        assert_eq!(err(&bad), SnapshotError::Corrupted, "flipped byte {at}");
    }
    let mut v = bytes.clone();
    v[8] = 99;
    assert_eq!(err(&v), SnapshotError::Version(99));
    let mut long = bytes.clone();
    long.push(0);
    assert!(matches!(err(&long), SnapshotError::Invalid(_)));
    assert!(err(&bytes[..bytes.len() / 2]).to_string().contains("truncated"));
}

#[test]
fn restored_corotational_run_continues_bit_for_bit() {
    let mut a = scene(Basis::Multigrid);
    a.set_law(Law::Corotational);
    for _ in 0..5 {
        a.step(0.01).unwrap();
    }
    let mut b = Simulation::from_bytes(&a.to_bytes()).unwrap();
    assert_eq!(b.law(), Law::Corotational);
    assert_eq!(b.warm_start_history().len(), 2, "the history, restored");
    for k in 0..5 {
        a.step(0.01).unwrap();
        b.step(0.01).unwrap();
        assert!(a.displacement().iter().zip(b.displacement()).all(|(x, y)| x.to_bits() == y.to_bits()), "step {k}");
    }
}

/// Adaptive leaves with every law: a run saved, restored and continued equals the one
/// that never stopped, bit for bit, across a refinement (a region forced to the finest
/// level after the save) and merges (the region released, the spring removed).
#[test]
fn adaptive_run_restored_across_refinements_and_merges_continues_bit_for_bit() {
    for law in [Law::Linear, Law::Corotational, Law::NeoHookean] {
        let p = BodyParams { max_level: 4, root: Some(RootCube { origin: [0.0; 3], size: 1.0 }), ..Default::default() };
        let body = Arc::new(Body::new(FillSource::Box { lo: [0.0, 0.1, 0.2], hi: [0.93, 0.6, 0.55] }, &p).unwrap());
        let mut a = Simulation::new(body.clone(), Material { young: 2e4, poisson: 0.4, rayleigh_stiffness: 0.01, rayleigh_mass: 0.3, ..Default::default() }).unwrap();
        a.set_law(law);
        a.solver = SolverParams { basis: Basis::Multigrid, tolerance: 1e-6, max_iterations: 100, ..Default::default() };
        let mut params = AdaptParams::for_body(4, body.cell_size(4));
        params.min_level = 2;
        params.interval = 1;
        params.min_change_fraction = 0.0;
        // The indicator alone would merge everything: the tolerance decides.
        params.refine_strain = 2.0;
        params.coarsen_strain = 1.0;
        params.coarsen_tolerance = 2e-3;
        a.set_adaptive(Some(params)).unwrap();
        a.fix_box([-1.0; 3], [0.1, 1.0, 1.0], [true; 3], [0.0; 3], false).unwrap();
        a.set_gravity([0.0, 0.0, -9.81]).unwrap();
        let s = a.add_spring([0.9, 0.35, 0.4], [0.95, 0.4, 0.6], 500.0).unwrap();
        let (mut refined, mut merged) = (0, 0);
        let mut b: Option<Simulation> = None;
        for k in 0..30 {
            for (i, sim) in std::iter::once(&mut a).chain(b.as_mut()).enumerate() {
                match k {
                    4 => {
                        let r = sim.force_level([0.4, 0.0, 0.0], [0.7, 1.0, 1.0], 4).unwrap().refined;
                        refined += if i == 0 { r } else { 0 };
                    }
                    12 => {
                        sim.clear_forced_levels();
                        sim.remove_spring(s).unwrap();
                    }
                    _ => {}
                }
            }
            if k == 2 {
                let bytes = a.to_bytes();
                let restored = Simulation::from_bytes(&bytes).unwrap();
                assert_eq!(restored.to_bytes(), bytes, "{law:?}: a restored state saves to the same bytes");
                assert_eq!(restored.discretization().cells().len(), a.discretization().cells().len());
                b = Some(restored);
            }
            let ia = a.step(0.01).unwrap();
            if let (Some(ad), true) = (&ia.adapt, b.is_some()) {
                merged += ad.merged;
            }
            if let Some(b) = b.as_mut() {
                let ib = b.step(0.01).unwrap();
                assert_eq!(ia.iterations, ib.iterations, "{law:?} step {k}");
                assert_eq!(ia.dofs, ib.dofs, "{law:?} step {k}");
                assert!(a.displacement().iter().zip(b.displacement()).all(|(x, y)| x.to_bits() == y.to_bits()), "{law:?} step {k}: u differs");
            }
        }
        assert!(refined > 0 && merged > 0, "{law:?}: refined {refined}, merged {merged}");
    }
}
