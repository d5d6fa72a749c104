//! DESIGN.md §9 verification on the Rust side.

use octoflex_core::*;
use std::sync::Arc;

/// The linear law: these checks are linear-elasticity oracles (the default law is corotational).
fn linear(mut sim: Simulation) -> Simulation {
    sim.set_law(Law::Linear);
    sim
}


fn mesh_body(level: u32) -> Body {
    let (v, f) = uv_sphere(0.4, 96, 48, [0.51, 0.49, 0.5]);
    let (m, r) = TriMesh::new(v, &f).unwrap();
    Body::new(FillSource::Mesh(m, r), &BodyParams { max_level: level, ..Default::default() }).unwrap()
}

fn unit_beam(level: u32) -> Arc<Body> {
    let p = BodyParams { max_level: level, root: Some(RootCube { origin: [0.0; 3], size: 1.0 }), ..Default::default() };
    Arc::new(Body::new(FillSource::Box { lo: [0.0; 3], hi: [1.0; 3] }, &p).unwrap())
}

#[test]
fn sphere_fill_volume_matches_mesh_volume() {
    for level in [3, 5, 6] {
        let b = mesh_body(level);
        let mesh_v = b.mesh_report.as_ref().unwrap().enclosed_volume;
        for l in 0..=level {
            let fv = b.fill_volume(l);
            assert!((fv / mesh_v - 1.0).abs() < 2e-3, "level {level}/{l}: fill volume {fv} vs mesh {mesh_v}");
        }
    }
}

#[test]
fn algorithm1_equals_st_k_s() {
    let body = Arc::new(mesh_body(2));
    let mat = Material { young: 3.0e4, poisson: 0.35, density: 900.0, ..Default::default() };
    let sim = linear(Simulation::new(body.clone(), mat).unwrap());
    let (kh, mh) = algorithm1::hierarchical_matrices(&body, &mat, 5000).unwrap();
    let h = &body.hierarchy;
    let nc = 3 * h.n_coefficients;
    let nf = 3 * body.node_count();
    let mut scratch = h.scratch();
    let mut col = vec![0.0; nf];
    let mut kcol = vec![0.0; nf];
    let mut out = vec![0.0; nc];
    let mut e = vec![0.0; nc];
    let (mut max_k, mut max_m, mut err_k, mut err_m) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for j in 0..nc {
        e.iter_mut().for_each(|x| *x = 0.0);
        e[j] = 1.0;
        h.apply_s(&e, &mut col, &mut scratch);
        sim.apply_stiffness(&col, &mut kcol);
        h.apply_st(&kcol, &mut out, &mut scratch);
        for i in 0..nc {
            max_k = max_k.max(kh[(i, j)].abs());
            err_k = err_k.max((kh[(i, j)] - out[i]).abs());
        }
        sim.apply_mass(&col, &mut kcol);
        h.apply_st(&kcol, &mut out, &mut scratch);
        for i in 0..nc {
            max_m = max_m.max(mh[(i, j)].abs());
            err_m = err_m.max((mh[(i, j)] - out[i]).abs());
        }
    }
    assert!(err_k <= 1e-12 * max_k, "K: {err_k} vs {max_k}");
    assert!(err_m <= 1e-12 * max_m, "M: {err_m} vs {max_m}");
}

#[test]
fn s_transpose_is_the_adjoint_of_s() {
    let body = mesh_body(4);
    let h = &body.hierarchy;
    let nc = 3 * h.n_coefficients;
    let nf = 3 * body.node_count();
    let a: Vec<f64> = (0..nc).map(|i| ((i * 7919) % 101) as f64 / 50.0 - 1.0).collect();
    let g: Vec<f64> = (0..nf).map(|i| ((i * 104729) % 97) as f64 / 48.0 - 1.0).collect();
    let mut s = h.scratch();
    let mut sa = vec![0.0; nf];
    h.apply_s(&a, &mut sa, &mut s);
    let mut stg = vec![0.0; nc];
    h.apply_st(&g, &mut stg, &mut s);
    let l: f64 = sa.iter().zip(&g).map(|(x, y)| x * y).sum();
    let r: f64 = a.iter().zip(&stg).map(|(x, y)| x * y).sum();
    assert!((l - r).abs() < 1e-10 * l.abs().max(1.0));
}

#[test]
fn patch_test_linear_field_is_exact() {
    let body = unit_beam(2);
    let mut sim = linear(Simulation::new(body.clone(), Material::default()).unwrap());
    let grad = [[1e-3, 2e-4, -3e-4], [5e-4, -1e-3, 7e-4], [-2e-4, 3e-4, 8e-4]];
    let field = |p: [f64; 3]| {
        let mut u = [1e-4, -2e-4, 3e-4];
        for i in 0..3 {
            for j in 0..3 {
                u[i] += grad[i][j] * p[j];
            }
        }
        u
    };
    for i in 0..body.node_count() {
        let p = body.node_position(i);
        if p.iter().any(|&x| x.abs() < 1e-12 || (x - 1.0).abs() < 1e-12) {
            sim.fix_nodes(&[i], [true; 3], field(p)).unwrap();
        }
    }
    sim.solver.tolerance = 1e-13;
    sim.solve_static().unwrap();
    for i in 0..body.node_count() {
        let u = field(body.node_position(i));
        for c in 0..3 {
            assert!((sim.displacement()[3 * i + c] - u[c]).abs() < 1e-14, "node {i}");
        }
    }
    // Constant strain => K u has zero force on interior nodes (and balances on the boundary).
    let r = sim.residual_forces();
    let total: [f64; 3] = (0..3).map(|c| (0..body.node_count()).map(|i| r[3 * i + c]).sum()).collect::<Vec<_>>().try_into().unwrap();
    assert!(total.iter().all(|x| x.abs() < 1e-9));
}

#[test]
fn hierarchical_equals_nodal_and_direct() {
    let body = Arc::new(mesh_body(4));
    let mut sim = linear(Simulation::new(body.clone(), Material { poisson: 0.4, ..Default::default() }).unwrap());
    let nodes = sim.nodes_in_box([-1.0; 3], [1.0, 1.0, 0.3]);
    assert!(!nodes.is_empty());
    sim.fix_nodes(&nodes, [true; 3], [0.0; 3]).unwrap();
    sim.set_gravity([0.0, -9.81, 0.0]).unwrap();
    sim.add_force([0.5, 0.5, 0.85], [1.0, 2.0, 3.0]).unwrap();
    sim.solve_static_direct().unwrap();
    let direct = sim.displacement().to_vec();
    let norm: f64 = direct.iter().map(|x| x * x).sum::<f64>().sqrt();
    let mut iters = Vec::new();
    for basis in [Basis::Nodal, Basis::Jacobi, Basis::Hierarchical] {
        sim.reset();
        sim.solver = SolverParams { basis, tolerance: 1e-10, max_iterations: 5000, ..Default::default() };
        let info = sim.solve_static().unwrap();
        iters.push(info.cg.iterations);
        let err: f64 = sim.displacement().iter().zip(&direct).map(|(a, b)| (a - b).powi(2)).sum::<f64>().sqrt();
        assert!(err < 1e-7 * norm, "{basis:?}: rel err {}", err / norm);
    }
    // Partly filled boundary cells make the nodal system ill-conditioned; block Jacobi
    // scaling is what fixes that (the unscaled hierarchical basis does not).
    assert!(iters[1] < iters[0], "jacobi needs fewer iterations than plain CG: {iters:?}");
}

#[test]
fn mass_gravity_and_reactions_balance() {
    let body = Arc::new(mesh_body(4));
    let mat = Material::default();
    let mut sim = linear(Simulation::new(body.clone(), mat).unwrap());
    let m = sim.total_mass();
    assert!((m / (mat.density * body.fill_volume(4)) - 1.0).abs() < 1e-12);
    sim.set_gravity([0.0, 0.0, -9.81]).unwrap();
    let f = sim.external_force();
    let fz: f64 = (0..body.node_count()).map(|i| f[3 * i + 2]).sum();
    assert!((fz / (-9.81 * m) - 1.0).abs() < 1e-12);
    let nodes = sim.nodes_in_box([-1.0; 3], [1.0, 1.0, 0.3]);
    sim.fix_nodes(&nodes, [true; 3], [0.0; 3]).unwrap();
    sim.add_force([0.5, 0.5, 0.8], [0.5, 0.0, 0.0]).unwrap();
    sim.solve_static_direct().unwrap();
    let r = sim.residual_forces();
    for c in 0..3 {
        let reaction: f64 = (0..body.node_count()).map(|i| r[3 * i + c]).sum();
        let load: f64 = [0.5, 0.0, -9.81 * m][c];
        assert!((reaction + load).abs() < 1e-8 * (9.81 * m), "axis {c}: reaction {reaction} load {load}");
    }
}

#[test]
fn unit_beam_tip_matches_reference_values() {
    // DESIGN.md §9: unit cube fixed at x = 0, E = 1e5, nu = 0.3, rho = 1000, g = 9.81.
    let body = unit_beam(3);
    let mut sim = linear(Simulation::new(body.clone(), Material::default()).unwrap());
    let fixed = sim.nodes_in_box([-1.0; 3], [0.0, 1.0, 1.0]);
    sim.fix_nodes(&fixed, [true; 3], [0.0; 3]).unwrap();
    sim.set_gravity([0.0, 0.0, -9.81]).unwrap();
    sim.solve_static_direct().unwrap();
    let tip = sim.probe(&[[1.0, 1.0, 1.0]]).unwrap()[0][2];
    assert!((tip / -0.2803787113 - 1.0).abs() < 1e-9, "gravity tip {tip}");
    sim.set_gravity([0.0; 3]).unwrap();
    sim.add_force([1.0, 1.0, 1.0], [0.0, 0.0, -10.0]).unwrap();
    sim.solve_static_direct().unwrap();
    let tip = sim.probe(&[[1.0, 1.0, 1.0]]).unwrap()[0][2];
    assert!((tip / -0.007125884863 - 1.0).abs() < 1e-9, "corner tip {tip}");
}

#[test]
fn springs_pull_toward_target_and_dynamics_stay_finite() {
    let body = unit_beam(2);
    let mat = Material { rayleigh_stiffness: 0.01, rayleigh_mass: 1.0, ..Default::default() };
    let mut sim = linear(Simulation::new(body.clone(), mat).unwrap());
    let fixed = sim.nodes_in_box([-1.0; 3], [0.0, 1.0, 1.0]);
    sim.fix_nodes(&fixed, [true; 3], [0.0; 3]).unwrap();
    let id = sim.add_spring([1.0, 0.5, 0.5], [1.0, 0.5, 0.8], 1e4).unwrap();
    sim.solve_static().unwrap();
    let a = sim.spring_anchor(id).unwrap();
    assert!(a[2] > 0.55 && a[2] < 0.8, "anchor moved up toward the target: {a:?}");
    sim.reset();
    sim.set_gravity([0.0, 0.0, -9.81]).unwrap();
    let mut e_prev = f64::INFINITY;
    for k in 0..2000 {
        let info = sim.step(0.01).unwrap();
        assert!(info.converged);
        if k > 1000 && k % 100 == 0 {
            let e = sim.energies();
            let total = e[0] + e[1] + e[2] + e[3];
            assert!(total <= e_prev + 1e-9 * total.abs().max(1e-12));
            e_prev = total;
        }
    }
    assert!(sim.displacement().iter().all(|x| x.is_finite()));
    let vmax = sim.velocity().iter().map(|x| x.abs()).fold(0.0, f64::max);
    assert!(vmax < 1e-3, "damped to rest: {vmax}");
}
