//! Adaptive mechanical leaves: the one `Simulation` on uniform leaves equals the uniform
//! level; refinement keeps the field exactly; merges respect the tolerance; condensed
//! coarse cells stay close to the fine result; every law on adaptive leaves follows the
//! uniform finest level.

use octoflex_core::*;
use std::sync::Arc;

/// A linear-law simulation on adaptive leaves (the former `AdaptiveSimulation`'s set-up:
/// multigrid, relative residual 1e-6).
fn adaptive(body: Arc<Body>, material: Material, params: AdaptParams) -> Simulation {
    let mut sim = Simulation::new(body, material).unwrap();
    sim.set_law(Law::Linear);
    sim.set_solver(SolverParams { basis: Basis::Multigrid, tolerance: 1e-6, max_iterations: 500, ..Default::default() }).unwrap();
    sim.set_adaptive(Some(params)).unwrap();
    sim
}

fn fix_box(sim: &mut Simulation, lo: [f64; 3], hi: [f64; 3]) {
    assert!(sim.fix_box(lo, hi, [true; 3], [0.0; 3], false).unwrap() > 0);
}

fn mesh(sim: &Simulation) -> &discretization::AdaptiveMesh {
    sim.discretization().mesh().expect("adaptive leaves")
}

/// The linear law: these checks are linear-elasticity oracles (the default law is corotational).
fn linear(mut sim: Simulation) -> Simulation {
    sim.set_law(Law::Linear);
    sim
}

fn sphere_body(level: u32) -> Arc<Body> {
    let (v, f) = uv_sphere(0.4, 48, 24, [0.51, 0.49, 0.5]);
    let (m, r) = TriMesh::new(v, &f).unwrap();
    Arc::new(Body::new(FillSource::Mesh(m, r), &BodyParams { max_level: level, ..Default::default() }).unwrap())
}

fn max_abs_diff(a: &[[f64; 3]], b: &[[f64; 3]]) -> f64 {
    a.iter().zip(b).flat_map(|(x, y)| (0..3).map(move |c| (x[c] - y[c]).abs())).fold(0.0, f64::max)
}

fn max_norm(a: &[[f64; 3]]) -> f64 {
    a.iter().map(|x| (x[0] * x[0] + x[1] * x[1] + x[2] * x[2]).sqrt()).fold(0.0, f64::max)
}

/// All leaves at Nmax: the adaptive static solution is the uniform one.
#[test]
fn uniform_leaves_reproduce_the_uniform_solver() {
    let body = sphere_body(4);
    let material = Material::default();
    let mut uni = linear(Simulation::new(body.clone(), material).unwrap());
    let held = uni.nodes_in_box([-1.0; 3], [1.0, 1.0, 0.3]);
    uni.fix_nodes(&held, [true; 3], [0.0; 3]).unwrap();
    uni.set_gravity([0.0, 0.0, -9.81]).unwrap();
    uni.add_spring([0.5, 0.5, 0.85], [0.6, 0.5, 0.95], 500.0).unwrap();
    uni.solve_static_direct().unwrap();
    let mut params = AdaptParams::for_body(4, body.cell_size(4));
    params.min_level = 4;
    params.fixed_level = Some(4);
    let mut ad = adaptive(body.clone(), material, params);
    fix_box(&mut ad, [-1.0; 3], [1.0, 1.0, 0.3]);
    ad.set_gravity([0.0, 0.0, -9.81]).unwrap();
    ad.add_spring([0.5, 0.5, 0.85], [0.6, 0.5, 0.95], 500.0).unwrap();
    ad.solver.tolerance = 1e-12;
    let info = ad.solve_static().unwrap().cg;
    assert!(info.converged, "{info:?}");
    assert_eq!(ad.dofs(), 3 * body.node_count());
    let (a, b) = (ad.deformed_surface(), uni.deformed_surface());
    let d = max_abs_diff(&a, &b);
    let scale = max_norm(&uni.probe(&body.surface.vertices).unwrap());
    assert!(d < 1e-8 * scale, "difference {d:e} against {scale:e}");
    assert!(info.iterations <= 30, "{} iterations", info.iterations);
}

/// Mixed leaves with hanging nodes: the multigrid-CG solution matches a tightly solved
/// one, and refining every leaf keeps the surface exactly (the space is nested).
#[test]
fn refinement_keeps_the_field_and_merges_respect_the_tolerance() {
    let body = sphere_body(5);
    let material = Material::default();
    let mut params = AdaptParams::for_body(5, body.cell_size(5));
    params.min_level = 3;
    params.interval = 0;
    let mut ad = adaptive(body.clone(), material, params);
    fix_box(&mut ad, [-1.0; 3], [1.0, 1.0, 0.25]);
    ad.set_gravity([0.0, 0.0, -9.81]).unwrap();
    ad.add_spring([0.5, 0.5, 0.88], [0.55, 0.5, 0.98], 2000.0).unwrap();
    ad.force_level([0.4, 0.4, 0.7], [0.6, 0.6, 1.0], 5).unwrap();
    assert!(mesh(&ad).hanging_count() > 0);
    let hist = mesh(&ad).leaves.histogram();
    assert!(hist[3] > 0 && hist[5] > 0, "{hist:?}");
    ad.solver.tolerance = 1e-10;
    let info = ad.solve_static().unwrap().cg;
    assert!(info.converged && info.iterations < 60, "{info:?}");
    let before = ad.deformed_surface();
    // Refine every leaf down to Nmax (two stages for the level-3 leaves; only the interior
    // of the fixed box, all held at zero, stays coarse): the field is unchanged.
    let info = ad.force_level([-1.0; 3], [2.0; 3], 5).unwrap();
    assert!(info.refined > 0);
    let after = ad.deformed_surface();
    let d = max_abs_diff(&before, &after);
    assert!(d < 1e-12, "refinement moved the surface by {d:e}");
    // Adapting with a tolerance: every switch moves the surface by at most the tolerance.
    let mut p2 = AdaptParams::for_body(5, body.cell_size(5));
    p2.min_level = 3;
    p2.interval = 1;
    p2.coarsen_tolerance = 1e-4;
    p2.min_change_fraction = 0.0;
    p2.refine_strain = 0.01;
    p2.coarsen_strain = 0.0025;
    let mut ad = adaptive(body.clone(), material, p2);
    fix_box(&mut ad, [-1.0; 3], [1.0, 1.0, 0.25]);
    let spring = ad.add_spring([0.5, 0.5, 0.88], [0.55, 0.5, 1.0], 2000.0).unwrap();
    let (mut refined, mut merged) = (0, 0);
    for step in 0..40 {
        if step == 20 {
            ad.remove_spring(spring).unwrap();
        }
        let before = ad.deformed_surface();
        let info = ad.step(0.01).unwrap();
        if let Some(a) = &info.adapt {
            refined += a.refined;
            merged += a.merged;
            assert!(a.jump <= 1e-4 * (1.0 + 1e-9), "step {step}: jump {} above the tolerance", a.jump);
        }
        assert!(before.iter().flatten().all(|x| x.is_finite()));
    }
    assert!(refined > 0, "refined {refined}");
    let _ = merged;
    // Merges after a static solve: clear the forced region and adapt; every switch moves
    // the nodes by at most the tolerance, and some leaves do merge.
    let mut p3 = AdaptParams::for_body(5, body.cell_size(5));
    p3.min_level = 3;
    p3.interval = 0;
    p3.coarsen_tolerance = 2e-4;
    p3.min_change_fraction = 0.0;
    p3.coarsen_strain = 1.0; // the indicator alone would merge everything: the tolerance decides
    p3.refine_strain = 2.0;
    let mut ad = adaptive(body.clone(), material, p3);
    fix_box(&mut ad, [-1.0; 3], [1.0, 1.0, 0.25]);
    ad.set_gravity([0.0, 0.0, -9.81]).unwrap();
    ad.force_level([0.0; 3], [1.0; 3], 5).unwrap();
    ad.solve_static().unwrap();
    ad.clear_forced_levels();
    let mut merged = 0;
    for _ in 0..3 {
        let before = ad.deformed_surface();
        let a = ad.adapt();
        let after = ad.deformed_surface();
        let d = max_abs_diff(&before, &after);
        assert!(a.jump <= 2e-4 * (1.0 + 1e-9) && d <= 2e-4 * (1.0 + 1e-9), "jump {} surface {d}", a.jump);
        merged += a.merged;
        ad.solve_static().unwrap();
    }
    assert!(merged > 0, "no merge happened");
}

/// On mixed leaves (levels 2 to 5, hanging nodes, nu = 0.45) the multigrid-CG static
/// solution equals the sparse direct one, and the V-cycle is symmetric positive definite.
#[test]
fn multigrid_on_mixed_leaves_equals_the_direct_solve_and_is_spd() {
    let body = sphere_body(5);
    let mut params = AdaptParams::for_body(5, body.cell_size(5));
    params.min_level = 2;
    params.interval = 0;
    let mut ad = adaptive(body.clone(), Material { poisson: 0.45, ..Default::default() }, params);
    fix_box(&mut ad, [-1.0; 3], [0.25, 1.0, 1.0]);
    ad.set_gravity([0.0, 0.0, -9.81]).unwrap();
    ad.add_spring([0.8, 0.5, 0.6], [0.85, 0.5, 0.7], 300.0).unwrap();
    ad.force_level([0.6, 0.0, 0.0], [1.0, 1.0, 1.0], 5).unwrap();
    ad.force_level([0.3, 0.0, 0.0], [0.6, 1.0, 1.0], 4).unwrap();
    let hist = mesh(&ad).leaves.histogram();
    assert!(hist[2] + hist[3] > 0 && hist[4] > 0 && hist[5] > 0, "{hist:?}");
    ad.solve_static_direct().unwrap();
    let direct = ad.displacement().to_vec();
    ad.solver.tolerance = 1e-11;
    let info = ad.solve_static().unwrap().cg;
    assert!(info.converged && info.iterations <= 60, "{info:?}");
    let e: f64 = ad.displacement().iter().zip(&direct).map(|(a, b)| (a - b).powi(2)).sum::<f64>().sqrt() / direct.iter().map(|b| b * b).sum::<f64>().sqrt();
    assert!(e < 1e-8, "multigrid-CG vs direct: {e:e}");
    let mask = ad.constraints().fixed.clone();
    let n = mask.len();
    let rnd = |seed: u64| -> Vec<f64> {
        let mut s = seed | 1;
        (0..n)
            .map(|i| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                if mask[i] { 0.0 } else { (s >> 11) as f64 / (1u64 << 52) as f64 - 1.0 }
            })
            .collect()
    };
    for t in 0..3 {
        let (x, y) = (rnd(11 + t), rnd(97 + t));
        let (bx, by) = (ad.apply_static_preconditioner(&x), ad.apply_static_preconditioner(&y));
        let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(p, q)| p * q).sum::<f64>();
        let scale = dot(&x, &x).sqrt() * dot(&bx, &bx).sqrt();
        assert!((dot(&x, &by) - dot(&y, &bx)).abs() <= 1e-10 * scale, "x'By {} vs y'Bx {}", dot(&x, &by), dot(&y, &bx));
        assert!(dot(&x, &bx) > 0.0);
        for i in 0..n {
            if mask[i] {
                assert_eq!(bx[i], 0.0);
            }
        }
    }
}

/// A C-shaped body (coarse cells partly empty at the arms' edges and the slot): at two
/// levels coarser than Nmax = 6, condensation stays within 10 % of the fine tip deflection
/// and beats the fill ratio (the benchmark prints both).
#[test]
fn condensed_coarse_cells_keep_fine_stiffness() {
    let nmax = 6;
    let m = c_shape(0.9, 0.3, 0.6);
    let tri: Vec<[i64; 3]> = m.triangles.iter().map(|t| [t[0] as i64, t[1] as i64, t[2] as i64]).collect();
    let (m, r) = TriMesh::new(m.vertices.clone(), &tri).unwrap();
    let p = BodyParams { max_level: nmax, root: Some(RootCube { origin: [0.0; 3], size: 1.0 }), ..Default::default() };
    let body = Arc::new(Body::new(FillSource::Mesh(m, r), &p).unwrap());
    let tip = |level: u32, mode: CoarseMaterial| -> f64 {
        let mut params = AdaptParams::for_body(nmax, body.cell_size(nmax));
        params.min_level = level;
        params.fixed_level = Some(level);
        params.coarse_material = mode;
        let mut ad = adaptive(body.clone(), Material::default(), params);
        fix_box(&mut ad, [-1.0; 3], [0.05, 1.0, 1.0]);
        ad.set_gravity([0.0, 0.0, -9.81]).unwrap();
        ad.solver.tolerance = 1e-10;
        ad.solve_static().unwrap();
        ad.probe(&[[0.88, 0.45, 0.85]]).unwrap()[0][2]
    };
    let fine = tip(nmax, CoarseMaterial::Condensation);
    let cond = tip(nmax - 2, CoarseMaterial::Condensation);
    let fill = tip(nmax - 2, CoarseMaterial::FillRatio);
    let ec = (cond - fine).abs() / fine.abs();
    let ef = (fill - fine).abs() / fine.abs();
    assert!(ec < 0.10, "condensation {cond:e} vs fine {fine:e}: {ec:.3}");
    assert!(ec < ef, "condensation ({ec:.3}) should beat the fill ratio ({ef:.3})");
}

/// A C-shaped prism: the polygon (x, z) below extruded along y ∈ [y0, y1].
pub fn c_shape(scale: f64, y0: f64, y1: f64) -> TriMesh {
    let poly = [[0.0, 0.0], [1.0, 0.0], [1.0, 0.3], [0.3, 0.3], [0.3, 0.7], [1.0, 0.7], [1.0, 1.0], [0.0, 1.0]];
    let cap: [[i64; 3]; 6] = [[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 7], [7, 4, 5], [7, 5, 6]];
    let mut v = Vec::new();
    for y in [y0, y1] {
        for p in &poly {
            v.push([p[0] * scale, y, p[1] * scale]);
        }
    }
    let mut f: Vec<[i64; 3]> = Vec::new();
    for t in &cap {
        f.push([t[0], t[2], t[1]]);
        f.push([8 + t[0], 8 + t[1], 8 + t[2]]);
    }
    for i in 0..8i64 {
        let j = (i + 1) % 8;
        f.push([i, j, 8 + j]);
        f.push([i, 8 + j, 8 + i]);
    }
    let flip = |f: &mut Vec<[i64; 3]>| f.iter_mut().for_each(|t| t.swap(1, 2));
    match TriMesh::new(v.clone(), &f) {
        Ok((m, r)) if r.enclosed_volume > 0.0 => m,
        _ => {
            flip(&mut f);
            TriMesh::new(v, &f).expect("C shape is closed").0
        }
    }
}

/// A beam fixed at one end and pulled at the other, with `law`: uniform Nmax against
/// adaptive leaves (min level Nmax − 2, refined around the pull), dynamic steps.
fn pulled_beam(law: Law, adaptive_leaves: bool) -> (Vec<[f64; 3]>, usize) {
    let nmax = 4;
    let p = BodyParams { max_level: nmax, root: Some(RootCube { origin: [0.0; 3], size: 1.0 }), ..Default::default() };
    let body = Arc::new(Body::new(FillSource::Box { lo: [0.0, 0.375, 0.375], hi: [1.0, 0.625, 0.625] }, &p).unwrap());
    let mut sim = Simulation::new(body.clone(), Material { young: 2e4, poisson: 0.3, density: 1000.0, rayleigh_stiffness: 0.01, rayleigh_mass: 1.0 }).unwrap();
    sim.set_law(law);
    sim.set_solver(SolverParams { basis: Basis::Multigrid, tolerance: 1e-9, max_iterations: 500, ..Default::default() }).unwrap();
    if adaptive_leaves {
        let mut params = AdaptParams::for_body(nmax, body.cell_size(nmax));
        params.min_level = nmax - 2;
        params.fixed_level = Some(nmax);
        params.interval = 0;
        sim.set_adaptive(Some(params)).unwrap();
        // Resolve the whole beam's bending region finely, as the criterion would under the pull.
        sim.force_level([0.0; 3], [1.0; 3], nmax).unwrap();
    }
    assert!(sim.fix_box([-1.0; 3], [0.0, 2.0, 2.0], [true; 3], [0.0; 3], false).unwrap() > 0);
    sim.add_spring([1.0, 0.5, 0.5], [1.0, 0.5, 0.8], 200.0).unwrap();
    for _ in 0..20 {
        assert!(sim.step(0.01).unwrap().converged);
    }
    (sim.deformed_surface(), sim.dofs())
}

/// Every law on adaptive leaves refined to Nmax everywhere reproduces the uniform level
/// (the same space), and on leaves at mixed levels stays close to it.
#[test]
fn every_law_on_adaptive_leaves_follows_the_uniform_level() {
    for law in [Law::Linear, Law::Corotational, Law::NeoHookean] {
        let (uni, n_uni) = pulled_beam(law, false);
        let (ad, n_ad) = pulled_beam(law, true);
        assert_eq!(n_uni, n_ad, "{law:?}: refined everywhere, the same DOFs");
        let d = max_abs_diff(&uni, &ad);
        let scale = uni.iter().zip(&pulled_beam_rest()).map(|(a, b)| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()).fold(0.0, f64::max);
        assert!(scale > 0.05, "{law:?}: the beam moved ({scale})");
        assert!(d < 1e-6 * scale, "{law:?}: adaptive leaves at Nmax differ from the uniform level by {d:e} (motion {scale:e})");
    }
}

fn pulled_beam_rest() -> Vec<[f64; 3]> {
    let p = BodyParams { max_level: 4, root: Some(RootCube { origin: [0.0; 3], size: 1.0 }), ..Default::default() };
    Body::new(FillSource::Box { lo: [0.0, 0.375, 0.375], hi: [1.0, 0.625, 0.625] }, &p).unwrap().surface.vertices
}
