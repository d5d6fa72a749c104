//! Multilevel preconditioners (issue 3): solutions equal the direct solve with arbitrary
//! constraints, springs and in implicit dynamics; constraints hold exactly.

use octoflex_core::*;
use std::sync::Arc;

/// The linear law: these checks are linear-elasticity oracles (the default law is corotational).
fn linear(mut sim: Simulation) -> Simulation {
    sim.set_law(Law::Linear);
    sim
}


fn sphere_body(level: u32) -> Arc<Body> {
    let (v, f) = uv_sphere(0.4, 64, 32, [0.51, 0.49, 0.5]);
    let (m, r) = TriMesh::new(v, &f).unwrap();
    Arc::new(Body::new(FillSource::Mesh(m, r), &BodyParams { max_level: level, ..Default::default() }).unwrap())
}

/// A scene with every kind of constraint and load: a fixed box, scattered single nodes
/// fixed on one or two axes with non-zero prescribed values, a spring, gravity, a force.
fn scene(level: u32, poisson: f64) -> Simulation {
    let body = sphere_body(level);
    let mut sim = linear(Simulation::new(body.clone(), Material { poisson, ..Default::default() }).unwrap());
    let bottom = sim.nodes_in_box([-1.0; 3], [1.0, 1.0, 0.25]);
    sim.fix_nodes(&bottom, [true; 3], [0.0; 3]).unwrap();
    let n = body.node_count();
    let scattered: Vec<usize> = (0..n).filter(|i| (i * 7919) % 97 == 0).collect();
    sim.fix_nodes(&scattered, [true, false, false], [1e-3, 0.0, 0.0]).unwrap();
    let more: Vec<usize> = (0..n).filter(|i| (i * 104729) % 131 == 3).collect();
    sim.fix_nodes(&more, [false, true, true], [0.0, -5e-4, 2e-4]).unwrap();
    sim.set_gravity([0.0, -9.81, -3.0]).unwrap();
    sim.add_force([0.5, 0.5, 0.85], [1.0, 2.0, -3.0]).unwrap();
    sim.add_spring([0.6, 0.4, 0.8], [0.7, 0.4, 0.9], 2e3).unwrap();
    sim
}

fn rel_err(a: &[f64], b: &[f64]) -> f64 {
    let d: f64 = a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>().sqrt();
    d / b.iter().map(|y| y * y).sum::<f64>().sqrt()
}

#[test]
fn multilevel_static_solutions_equal_the_direct_solve_and_constraints_hold_exactly() {
    for poisson in [0.3, 0.45] {
        let mut sim = scene(5, poisson);
        sim.solve_static_direct().unwrap();
        let direct = sim.displacement().to_vec();
        for (basis, coarse) in [(Basis::Multigrid, 1000), (Basis::Multigrid, 30), (Basis::Bpx, 1000)] {
            sim.reset();
            sim.multigrid.coarse_max_dofs = coarse;
            sim.invalidate_preconditioner();
            sim.solver = SolverParams { basis, tolerance: 1e-11, max_iterations: 2000, ..Default::default() };
            let info = sim.solve_static().unwrap();
            let e = rel_err(sim.displacement(), &direct);
            assert!(e < 1e-8, "{basis:?} (coarse {coarse}), nu {poisson}: error {e:.2e} after {} iterations", info.cg.iterations);
            let c = sim.constraints();
            for i in 0..direct.len() {
                if c.fixed[i] {
                    assert_eq!(sim.displacement()[i], c.prescribed[i], "fixed DOF {i} holds exactly");
                }
            }
            if basis == Basis::Multigrid {
                assert!(info.cg.iterations <= 25, "multigrid, nu {poisson}: {} iterations to 1e-11", info.cg.iterations);
            }
        }
    }
}

#[test]
fn multigrid_steps_equal_tightly_solved_jacobi_steps() {
    // Implicit Euler: (M(1 + h beta) + (h alpha + h^2) K + h^2 K_s) dv = rhs, with a spring.
    let mut a = scene(4, 0.4);
    let mut b = scene(4, 0.4);
    let mat = Material { poisson: 0.4, rayleigh_stiffness: 0.01, rayleigh_mass: 0.5, ..Default::default() };
    a.set_material(mat).unwrap();
    b.set_material(mat).unwrap();
    a.solver = SolverParams { basis: Basis::Multigrid, tolerance: 1e-12, max_iterations: 500, ..Default::default() };
    b.solver = SolverParams { basis: Basis::Jacobi, tolerance: 1e-13, max_iterations: 20000, ..Default::default() };
    for _ in 0..5 {
        let ia = a.step(0.01).unwrap();
        b.step(0.01).unwrap();
        assert!(ia.iterations <= 20, "multigrid step: {} iterations", ia.iterations);
    }
    let e = rel_err(a.displacement(), b.displacement());
    assert!(e < 1e-8, "multigrid vs jacobi trajectory: {e:.2e}");
    let c = a.constraints();
    for i in 0..c.fixed.len() {
        if c.fixed[i] {
            assert!((a.displacement()[i] - c.prescribed[i]).abs() <= 1e-15 + 1e-12 * c.prescribed[i].abs(), "DOF {i}");
        }
    }
}

#[test]
fn multigrid_iterations_stay_flat_as_the_octree_deepens() {
    let mut counts = Vec::new();
    for level in [3, 4, 5] {
        let mut sim = scene(level, 0.45);
        sim.solver = SolverParams { basis: Basis::Multigrid, tolerance: 1e-8, max_iterations: 500, ..Default::default() };
        counts.push(sim.solve_static().unwrap().cg.iterations);
    }
    let (first, last) = (counts[0] as f64, *counts.last().unwrap() as f64);
    assert!(last <= 1.3 * first + 2.0, "iterations to 1e-8 per level: {counts:?}");
}

/// The first coarse level's two-cycle correction (the default) against a plain V-cycle:
/// the same solution, fewer CG iterations, on a static solve and an implicit step of a
/// body with four levels (coarse_max_dofs 300).
#[test]
fn two_cycles_on_the_first_coarse_level_need_fewer_iterations_than_a_v_cycle() {
    let mut counts = Vec::new();
    let mut solutions = Vec::new();
    for cycles in [1, 2] {
        let mut sim = scene(5, 0.45);
        sim.multigrid.coarse_max_dofs = 300;
        sim.multigrid.first_coarse_cycles = cycles;
        sim.solver = SolverParams { basis: Basis::Multigrid, tolerance: 1e-10, max_iterations: 500, ..Default::default() };
        let stat = sim.solve_static().unwrap().cg.iterations;
        solutions.push(sim.displacement().to_vec());
        sim.reset();
        sim.set_material(Material { poisson: 0.45, rayleigh_stiffness: 0.01, rayleigh_mass: 0.1, ..Default::default() }).unwrap();
        sim.solver.tolerance = 1e-6;
        let dynamic: usize = (0..3).map(|_| sim.step(0.01).unwrap().iterations).sum();
        counts.push((stat, dynamic));
    }
    println!("CG iterations (static to 1e-10, 3 steps to 1e-6): V-cycle {:?}, two cycles {:?}", counts[0], counts[1]);
    assert!(rel_err(&solutions[1], &solutions[0]) < 1e-8);
    assert!(counts[1].0 < counts[0].0 && counts[1].1 < counts[0].1, "{counts:?}");
}
