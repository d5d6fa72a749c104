//! Tests of the nonlinear laws in the simulation.
use super::*;
use super::evaluate::cell_values;
use crate::fem::corotational;
use crate::fem::hex8::unit_stiffness;
use crate::fem::Material;
use crate::simulation::info::SolverParams;
use crate::simulation::operators::MultilevelPre;
use std::sync::Arc;
use crate::body::{Body, BodyParams, FillSource};
use crate::geometry::octree::RootCube;
use crate::solver::multigrid::LocalSmoothing;

/// The parallel per-node gather of `evaluate` and of the node rotations gives the bits
/// of the serial scatter over the cells in order (the former code, written out here).
#[test]
fn parallel_force_and_node_rotation_sums_match_the_serial_scatter_bitwise() {
    let p = BodyParams { max_level: 3, root: Some(RootCube { origin: [0.0; 3], size: 1.0 }), ..Default::default() };
    let body = Arc::new(Body::new(FillSource::Box { lo: [0.0; 3], hi: [0.93, 0.61, 0.47] }, &p).unwrap());
    let mut sim = Simulation::new(body.clone(), Material::default()).unwrap();
    sim.set_law(Law::Corotational);
    let n = sim.dofs();
    let u: Vec<f64> = (0..n).map(|i| 0.05 * ((i as f64) * 0.37).sin()).collect();
    let lin = sim.evaluate(Law::Corotational, &u, false);
    let l = body.max_level();
    let h = body.cell_size(l);
    let fill = &body.octree.levels[l as usize].fill;
    let (lambda, mu) = sim.material.lame();
    let k1 = unit_stiffness(lambda, mu);
    let mut force = vec![0.0; n];
    let mut energy = 0.0;
    let mut sum = vec![[0.0; 9]; body.node_count()];
    for (c, nodes) in body.cell_nodes().iter().enumerate() {
        let uc = cell_values(nodes, &u);
        let (r, _) = corotational::cell_rotation(&uc, h);
        let (r, f, e) = corotational::element_with_rotation(&k1, &uc, h, fill[c] * h, &r);
        assert_eq!(r, lin.rotations[c]);
        for a in 0..8 {
            for d in 0..3 {
                force[3 * nodes[a] as usize + d] += f[3 * a + d];
            }
            for q in 0..9 {
                sum[nodes[a] as usize][q] += r[q];
            }
        }
        energy += e;
    }
    assert!(force.iter().zip(&lin.force).all(|(a, b)| a.to_bits() == b.to_bits()), "force bits differ");
    assert_eq!(energy.to_bits(), lin.energy.to_bits());
    let nodes = sim.node_rotations(&lin.rotations);
    for (i, m) in sum.iter().enumerate() {
        let want = corotational::to_rows(&corotational::polar_rotation(&nalgebra::Matrix3::from_row_slice(m)));
        assert_eq!(nodes[i], want, "node {i}");
    }
}

/// The step's corotational force through the rotated matrix-free kernel equals the
/// element path of `evaluate` (rotations and inverted count bit for bit, forces to
/// round-off), with every kernel this CPU runs, on a twisted, partially filled body
/// that is also rotated rigidly by 150° and moved by a metre.
#[test]
fn kernel_corotational_force_equals_the_element_force() {
    use crate::assembly::{MatrixFreeKernel, MatrixFreeOperator, MatrixFreeParams};
    let p = BodyParams { max_level: 4, root: Some(RootCube { origin: [0.0; 3], size: 1.0 }), ..Default::default() };
    let body = Arc::new(Body::new(FillSource::Box { lo: [0.0, 0.03, 0.0], hi: [0.97, 0.6, 0.47] }, &p).unwrap());
    let mut sim = Simulation::new(body.clone(), Material::default()).unwrap();
    sim.set_law(Law::Corotational);
    let q = nalgebra::Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(nalgebra::Vector3::new(0.3, -0.5, 0.8)), 150f64.to_radians());
    for rigid in [false, true] {
        let u: Vec<f64> = (0..body.node_count())
            .flat_map(|i| {
                let x: [f64; 3] = body.node_position(i);
                // A twist about x plus a wobble, then (optionally) a rigid motion.
                let t: f64 = 0.8 * x[0];
                let (c, s) = (t.cos(), t.sin());
                let y = [x[0] + 0.02 * (7.0 * x[2]).sin(), c * (x[1] - 0.3) - s * (x[2] - 0.2) + 0.3, s * (x[1] - 0.3) + c * (x[2] - 0.2) + 0.2];
                let y = if rigid { (q * nalgebra::Vector3::from(y)).into() } else { y };
                let off = if rigid { 1.0 } else { 0.0 };
                [y[0] - x[0] + off, y[1] - x[1], y[2] - x[2] - off]
            })
            .collect();
        let want = sim.evaluate(Law::Corotational, &u, false);
        let (rot, _, inverted) = sim.cell_rotations_at(&u);
        assert_eq!(rot, want.rotations);
        assert_eq!(inverted, want.inverted);
        let scale = want.force.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        assert!(scale > 0.0);
        for kernel in [MatrixFreeKernel::Portable, MatrixFreeKernel::Avx2, MatrixFreeKernel::Avx512].into_iter().filter(|k| k.is_supported()) {
            let mf = MatrixFreeOperator::with_params(&body, &sim.material, &MatrixFreeParams { kernel: Some(kernel), ..Default::default() });
            let mut f = vec![f64::NAN; u.len()];
            mf.corotational_force(&rot, &u, &mut f);
            let err = f.iter().zip(&want.force).fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
            assert!(err <= 1e-12 * scale, "{kernel:?}, rigid {rigid}: {err:e} against {scale:e}");
        }
        sim.linearize_for_step(&u);
        let lin = sim.lin.as_ref().unwrap();
        assert_eq!(lin.rotations, want.rotations);
        assert!(lin.force.iter().zip(&want.force).all(|(a, b)| (a - b).abs() <= 1e-12 * scale));
    }
}

/// A step reports where its time went: the phases lie within the step's wall time,
/// and only the corotated multigrid refreshes a preconditioner at every step.
#[test]
fn step_phases_add_up_within_the_step() {
    for (law, basis) in [(Law::Linear, Basis::Multigrid), (Law::Corotational, Basis::Multigrid), (Law::Corotational, Basis::Jacobi)] {
        let (_, mut sim) = crate::test_scenes::constrained_half_filled_box();
        sim.set_gravity([0.0, 0.0, -9.81]).unwrap();
        sim.set_law(law);
        sim.set_solver(SolverParams { basis, tolerance: 0.0, max_iterations: 2, ..Default::default() }).unwrap();
        for k in 0..3 {
            let info = sim.step(0.01).unwrap();
            let p = info.phases;
            assert!([p.forces, p.preconditioner_refresh, p.start, p.cg].iter().all(|&t| t >= 0.0), "{p:?}");
            assert!(p.forces > 0.0 && p.cg > 0.0, "{p:?}");
            assert!(p.forces + p.preconditioner_refresh + p.start + p.cg <= info.wall_time, "{p:?} vs {}", info.wall_time);
            let refreshes = law == Law::Corotational && basis == Basis::Multigrid;
            assert_eq!(p.preconditioner_refresh > 0.0, refreshes, "{law:?} {basis:?}: {p:?}");
            // The start combines earlier solutions from the second step on.
            assert_eq!(p.start > 0.0, k > 0, "{law:?} {basis:?} step {k}: {p:?}");
        }
    }
}

/// The corotated V-cycle stays symmetric positive definite at a strongly and unevenly
/// rotated state (a twisted, partially filled body, one-axis constraints included):
/// `xᵀBy = yᵀBx`, `xᵀBx > 0`; with two levels and with four levels and the first coarse
/// level's two-cycle correction; with the local smoothing step on some nodes, on every
/// free node, and without it (the extra degree everywhere).
#[test]
fn corotated_vcycle_is_symmetric_positive_definite_when_rotated() {
    for coarse in [1000, 100] {
        for strain in [0.5, 0.0, f64::INFINITY, 1e9] {
            corotated_vcycle_is_spd(coarse, strain);
        }
    }
}

fn corotated_vcycle_is_spd(coarse_max_dofs: usize, local_smoothing_strain: f64) {
    let (body, mut sim) = crate::test_scenes::constrained_half_filled_box();
    sim.multigrid.coarse_max_dofs = coarse_max_dofs;
    sim.multigrid.first_coarse_cycles = 2;
    sim.multigrid.local_smoothing_strain = local_smoothing_strain;
    sim.set_law(Law::Corotational);
    assert_eq!(sim.tangent_preconditioner(), TangentPreconditioner::Corotated);
    sim.set_solver(SolverParams { basis: Basis::Multigrid, tolerance: 0.0, max_iterations: 1, ..Default::default() }).unwrap();
    // Twist about x by up to 150° along the body, plus noise.
    let n = body.node_count();
    let mut u = vec![0.0; 3 * n];
    for i in 0..n {
        let x = body.node_position(i);
        let t = 2.6 * x[0];
        let (y, z) = (x[1] - 0.3, x[2] - 0.25);
        u[3 * i + 1] = y * t.cos() - z * t.sin() - y + 0.01 * ((i as f64) * 0.7).sin();
        u[3 * i + 2] = y * t.sin() + z * t.cos() - z + 0.01 * ((i as f64) * 1.3).cos();
    }
    sim.linearize(&u);
    let (cm, ck, cs) = (1.0, 2e-4, 1e-4);
    sim.prepare_multilevel(cm, ck, cs);
    sim.corotate_levels();
    let mut cache = sim.multilevel.take().unwrap();
    let MultilevelPre::Mg(mg) = &mut cache.pre else { panic!("multigrid") };
    assert_eq!(mg.first_coarse_single_cycle(), coarse_max_dofs == 1000, "coarse {coarse_max_dofs}");
    let mask = sim.constraints.fixed.clone();
    let fine = |p: &[f64], q: &mut [f64]| sim.apply_system(cm, ck, cs, p, q);
    let free = (0..n).filter(|&i| (0..3).all(|d| !mask[3 * i + d])).count();
    let set = cache.local.as_ref();
    let selected = set.map(|s| s.nodes.len());
    // (The extra degree everywhere exactly where no node gets the local step.)
    match local_smoothing_strain {
        t if t == f64::INFINITY => assert!(selected.is_none()),
        1e9 => assert_eq!(selected, Some(0)),
        0.0 => assert_eq!(selected, Some(free)),
        _ => assert!(selected.is_some_and(|k| k > 0 && k < free), "{selected:?} of {free} nodes"),
    }
    let degree = sim.multigrid.smoother_degree;
    assert_eq!(mg.fine_smoother_degree(), if selected.unwrap_or(0) == 0 { degree + 1 } else { degree });
    let lin = sim.lin.as_ref().unwrap();
    let local_apply = |p: &[f64], q: &mut [f64]| sim.apply_system_local(set.unwrap(), lin, cm, ck, cs, p, q);
    let local = set.map(|s| LocalSmoothing { nodes: &s.nodes, apply: &local_apply });
    let mut pre = mg.with_fine_local(&body.hierarchy, &fine, local);
    for trial in 0..4 {
        let mut x: Vec<f64> = (0..3 * n).map(|i| ((i * 7 + trial * 13) as f64 * 0.618).sin()).collect();
        let mut y: Vec<f64> = (0..3 * n).map(|i| ((i * 3 + trial * 29) as f64 * 1.414).cos()).collect();
        for i in 0..3 * n {
            if mask[i] {
                x[i] = 0.0;
                y[i] = 0.0;
            }
        }
        crate::test_scenes::assert_symmetric_positive(&mut pre, &x, &y, 1e-9, &format!("corotated V-cycle, coarse {coarse_max_dofs}, local smoothing strain {local_smoothing_strain}"));
    }
}

/// The corner-block shortcut `β ((R s)(R s)ᵀ − s sᵀ)` of `rotated_diagonal_change`
/// equals `R K1_aa Rᵀ − K1_aa` summed over the cells (the unit cube's corner blocks have
/// the form `α I + β s sᵀ`).
#[test]
fn rotated_diagonal_change_equals_the_rotated_corner_blocks() {
    let p = BodyParams { max_level: 3, root: Some(RootCube { origin: [0.0; 3], size: 1.0 }), ..Default::default() };
    let body = Arc::new(Body::new(FillSource::Box { lo: [0.0; 3], hi: [0.93, 0.61, 0.47] }, &p).unwrap());
    let sim = Simulation::new(body.clone(), Material { poisson: 0.41, ..Default::default() }).unwrap();
    let cells = body.cell_nodes();
    let rot: Vec<[f64; 9]> = (0..cells.len())
        .map(|c| corotational::to_rows(&nalgebra::Rotation3::from_euler_angles(0.3 * c as f64, 1.0 - 0.2 * c as f64, 0.05 * c as f64).into_inner()))
        .collect();
    let got = sim.rotated_diagonal_change(&rot);
    let l = body.max_level();
    let h = body.cell_size(l);
    let fill = &body.octree.levels[l as usize].fill;
    let (lambda, mu) = sim.material.lame();
    let k1 = unit_stiffness(lambda, mu);
    let mut want = vec![[0.0; 9]; body.node_count()];
    for (c, nodes) in cells.iter().enumerate() {
        for a in 0..8 {
            let w = fill[c] * h;
            let rb = corotational::rotated_block(&k1, &rot[c], a, a, w);
            for q in 0..9 {
                want[nodes[a] as usize][q] += rb[q] - w * k1[(3 * a + q / 3, 3 * a + q % 3)];
            }
        }
    }
    let scale = want.iter().flatten().fold(0.0f64, |m, x| m.max(x.abs()));
    for (g, w) in got.iter().flatten().zip(want.iter().flatten()) {
        assert!((g - w).abs() <= 1e-12 * scale, "{g} vs {w}");
    }
}

#[test]
fn rotated_matrix_free_equals_assembled_rotated_tangent() {
    let p = BodyParams { max_level: 3, root: Some(RootCube { origin: [0.0; 3], size: 1.0 }), ..Default::default() };
    let body = Arc::new(Body::new(FillSource::Box { lo: [0.0; 3], hi: [0.93, 0.61, 0.47] }, &p).unwrap());
    let mut sim = Simulation::new(body.clone(), Material::default()).unwrap();
    sim.set_law(Law::Corotational);
    let n = sim.dofs();
    let u: Vec<f64> = (0..n).map(|i| 0.05 * ((i as f64) * 0.37).sin()).collect();
    sim.linearize(&u);
    let lin = sim.lin.as_ref().unwrap();
    let x: Vec<f64> = (0..n).map(|i| ((i as f64) * 1.3).cos()).collect();
    let mut y = vec![0.0; n];
    sim.apply_tangent_combined(lin, 0.7, 2.0, &x, &mut y);
    let t = sim.assemble_rotated(&lin.rotations);
    let mut want = vec![0.0; n];
    sim.ops.assembled().stiffness.apply_combined(&[(2.0, &t), (0.7, &sim.ops.assembled().mass)], &x, &mut want);
    let err = norm(&y.iter().zip(&want).map(|(a, b)| a - b).collect::<Vec<_>>()) / norm(&want);
    assert!(err < 1e-12, "{err}");
}

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}
