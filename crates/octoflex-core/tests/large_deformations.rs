//! Large deformations (issue 4): corotational and stable Neo-Hookean laws.
//! Run with `--nocapture` to see the measured numbers.

use octoflex_core::*;
use std::sync::Arc;

/// The linear law: these checks are linear-elasticity oracles (the default law is corotational).
fn linear(mut sim: Simulation) -> Simulation {
    sim.set_law(Law::Linear);
    sim
}

fn boxed(lo: [f64; 3], hi: [f64; 3], root: f64, level: u32) -> Arc<Body> {
    let p = BodyParams { max_level: level, root: Some(RootCube { origin: [0.0; 3], size: root }), ..Default::default() };
    Arc::new(Body::new(FillSource::Box { lo, hi }, &p).unwrap())
}

/// A sphere-ish body with partial fills (a UV sphere mesh).
fn sphere_body(level: u32) -> Arc<Body> {
    let (v, f) = uv_sphere(0.4, 48, 24, [0.51, 0.49, 0.5]);
    let (m, rep) = TriMesh::new(v, &f).unwrap();
    Arc::new(Body::new(FillSource::Mesh(m, rep), &BodyParams { max_level: level, ..Default::default() }).unwrap())
}

/// Deterministic xorshift in [0, 1).
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

fn rotation(axis: [f64; 3], angle: f64) -> [[f64; 3]; 3] {
    let n = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
    let [x, y, z] = [axis[0] / n, axis[1] / n, axis[2] / n];
    let (s, c) = angle.sin_cos();
    let t = 1.0 - c;
    [
        [t * x * x + c, t * x * y - s * z, t * x * z + s * y],
        [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
        [t * x * z - s * y, t * y * z + s * x, t * z * z + c],
    ]
}

fn max_abs(v: &[f64]) -> f64 {
    v.iter().fold(0.0f64, |m, x| m.max(x.abs()))
}

/// Force scale of a unit strain on one fine cell: `E h²`.
fn force_scale(sim: &Simulation) -> f64 {
    let h = sim.body().cell_size(sim.body().max_level());
    sim.material().young * h * h
}

#[test]
fn rigid_motions_give_zero_force_for_corotational_and_neo_hookean_not_linear() {
    let body = sphere_body(4);
    let mut sim = Simulation::new(body.clone(), Material { young: 3e4, poisson: 0.45, density: 1000.0, ..Default::default() }).unwrap();
    let scale = force_scale(&sim);
    let mut rng = Rng(0x1234_5678_9abc_def1);
    let n = body.node_count();
    let mut worst = [0.0f64; 3];
    let mut linear_min = f64::INFINITY;
    for trial in 0..12 {
        let axis = [rng.next() - 0.5, rng.next() - 0.5, rng.next() - 0.5];
        // Angles up to 180°, the last trial exactly 180°.
        let angle = if trial == 11 { std::f64::consts::PI } else { std::f64::consts::PI * rng.next() };
        let q = rotation(axis, angle);
        let t = [rng.next() - 0.5, 2.0 * rng.next(), -3.0 * rng.next()];
        let mut u = vec![0.0; 3 * n];
        for i in 0..n {
            let x = body.node_position(i);
            for r in 0..3 {
                u[3 * i + r] = q[r][0] * x[0] + q[r][1] * x[1] + q[r][2] * x[2] + t[r] - x[r];
            }
        }
        for (k, law) in [Law::Linear, Law::Corotational, Law::NeoHookean].into_iter().enumerate() {
            sim.set_law(law);
            let f = sim.elastic_force_at(&u);
            let rel = max_abs(&f) / scale;
            worst[k] = worst[k].max(rel);
            if law == Law::Linear && angle > 0.3 {
                linear_min = linear_min.min(rel);
            }
        }
    }
    println!("rigid motions (max |f| / (E h^2)): linear {:.3e} (min over angles > 0.3 rad {:.3e}), corotational {:.3e}, neo-hookean {:.3e}", worst[0], linear_min, worst[1], worst[2]);
    assert!(worst[1] < 1e-11, "corotational spurious force {}", worst[1]);
    assert!(worst[2] < 1e-11, "neo-hookean spurious force {}", worst[2]);
    // Linear elasticity is not rotation invariant: a rotation produces a large spurious force.
    assert!(linear_min > 1e-2, "linear should show the spurious force, got {linear_min}");
}

fn tip_z(sim: &Simulation) -> f64 {
    sim.probe(&[[1.0, 1.0, 1.0]]).unwrap()[0][2]
}

#[test]
fn small_loads_agree_with_linear_on_the_cube_beam() {
    let body = boxed([0.0; 3], [1.0; 3], 1.0, 3);
    let mut sim = Simulation::new(body, Material::default()).unwrap();
    let fixed = sim.nodes_in_box([0.0, 0.0, 0.0], [0.0, 1.0, 1.0]);
    sim.fix_nodes(&fixed, [true; 3], [0.0; 3]).unwrap();
    // 1/100 of the benchmark's gravity: tip deflection 0.28 % of the length.
    sim.set_gravity([0.0, 0.0, -0.0981]).unwrap();
    sim.set_solver(SolverParams { basis: Basis::Multigrid, tolerance: 1e-10, max_iterations: 500, ..Default::default() }).unwrap();
    sim.solve_static().unwrap();
    let lin = tip_z(&sim);
    let mut out = vec![];
    for law in [Law::Corotational, Law::NeoHookean] {
        sim.reset();
        sim.set_law(law);
        let info = sim.solve_static().unwrap();
        let z = tip_z(&sim);
        let rel = (z / lin - 1.0).abs();
        println!("small load: {} tip z {z:.6e} vs linear {lin:.6e}: {:.4} % ({} Newton iterations)", law.name(), 100.0 * rel, info.newton_iterations);
        out.push(rel);
        assert!(rel < 0.01, "{}: {rel}", law.name());
    }
}

/// Centre line of the cantilever: the nodes at (x, a/2, a/2), ordered by x.
fn centre_line(sim: &Simulation, a: f64, h: f64) -> Vec<usize> {
    let mut nodes = sim.nodes_in_box([0.0, a / 2.0, a / 2.0], [100.0, a / 2.0, a / 2.0]);
    nodes.sort_by(|&i, &j| sim.body().node_position(i)[0].partial_cmp(&sim.body().node_position(j)[0]).unwrap());
    assert!(nodes.len() > 4, "centre line needs nodes (h = {h})");
    nodes
}

/// Deformed volume `Σ_c fill_c ∫ det F` over the fine cells (8 Gauss points each).
fn deformed_volume(sim: &Simulation) -> f64 {
    let body = sim.body();
    let l = body.max_level();
    let h = body.cell_size(l);
    let fill = &body.octree.levels[l as usize].fill;
    let u = sim.displacement();
    let grads = neo_hookean::gauss_gradients(h);
    let mut vol = 0.0;
    for (c, nodes) in body.cell_nodes().iter().enumerate() {
        for g in &grads {
            let mut f = [[0.0; 3]; 3];
            for i in 0..3 {
                f[i][i] = 1.0;
            }
            for a in 0..8 {
                for i in 0..3 {
                    for j in 0..3 {
                        f[i][j] += u[3 * nodes[a] as usize + i] * g[a][j];
                    }
                }
            }
            let det = f[0][0] * (f[1][1] * f[2][2] - f[1][2] * f[2][1]) - f[0][1] * (f[1][0] * f[2][2] - f[1][2] * f[2][0]) + f[0][2] * (f[1][0] * f[2][1] - f[1][1] * f[2][0]);
            vol += fill[c] * det * h * h * h / 8.0;
        }
    }
    vol
}

/// Length change, volume change and tip angle (degrees below horizontal) of the centre line.
fn cantilever_measures(sim: &Simulation, line: &[usize], l0: f64, v0: f64) -> (f64, f64, f64) {
    let u = sim.displacement();
    let pos = |i: usize| {
        let x = sim.body().node_position(i);
        [x[0] + u[3 * i], x[1] + u[3 * i + 1], x[2] + u[3 * i + 2]]
    };
    let mut len = 0.0;
    for w in line.windows(2) {
        let (p, q) = (pos(w[0]), pos(w[1]));
        len += ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt();
    }
    let (p, q) = (pos(line[line.len() - 2]), pos(line[line.len() - 1]));
    let angle = (-(q[2] - p[2])).atan2(q[0] - p[0]).to_degrees();
    (len / l0 - 1.0, deformed_volume(sim) / v0 - 1.0, angle)
}

#[test]
fn soft_cantilever_past_45_degrees_keeps_length_and_volume_with_corotational() {
    // 4:1 beam 0.4 × 0.1 × 0.1 m, fixed at x = 0, E = 1e5 Pa, under gravity.
    let (len, a, level) = (0.4, 0.1, 5);
    let body = boxed([0.0; 3], [len, a, a], len, level);
    let h = body.cell_size(level);
    let mut sim = linear(Simulation::new(body.clone(), Material { young: 1e5, poisson: 0.3, density: 1000.0, ..Default::default() }).unwrap());
    let fixed = sim.nodes_in_box([0.0; 3], [0.0, a, a]);
    sim.fix_nodes(&fixed, [true; 3], [0.0; 3]).unwrap();
    sim.set_solver(SolverParams { basis: Basis::Multigrid, tolerance: 1e-8, max_iterations: 500, ..Default::default() }).unwrap();
    let line = centre_line(&sim, a, h);
    let v0 = deformed_volume(&sim);
    let g = 9.81;
    sim.set_gravity([0.0, 0.0, -g]).unwrap();
    sim.solve_static().unwrap();
    let (dl_lin, dv_lin, ang_lin) = cantilever_measures(&sim, &line, len, v0);
    sim.reset();
    sim.set_law(Law::Corotational);
    // Load in increments (Newton from the previous equilibrium).
    let steps: usize = std::env::var("COROT_STEPS").map(|s| s.parse().unwrap()).unwrap_or(8);
    // The corotational tangent holds R fixed, so its Newton iterations converge linearly:
    // a 1e-4 relative residual is plenty for 2 % length/volume measurements.
    sim.set_newton_params(NewtonParams { tolerance: 1e-4, max_iterations: 200, line_search: std::env::var("COROT_NOLS").is_err() }).unwrap();
    sim.set_solver(SolverParams { basis: Basis::Multigrid, tolerance: 1e-6, max_iterations: 500, ..Default::default() }).unwrap();
    if std::env::var("COROT_REBUILD").is_ok() {
        sim.set_tangent_preconditioner(TangentPreconditioner::Rebuild);
    }
    let mut newton = 0;
    let t0 = std::time::Instant::now();
    for k in 1..=steps {
        sim.set_gravity([0.0, 0.0, -g * k as f64 / steps as f64]).unwrap();
        let info = sim.solve_static().unwrap();
        println!("load step {k}: {} Newton iterations, {} CG iterations", info.newton_iterations, info.cg.iterations);
        newton += info.newton_iterations;
    }
    println!("corotational static: {:.2} s", t0.elapsed().as_secs_f64());
    let (dl_cr, dv_cr, ang_cr) = cantilever_measures(&sim, &line, len, v0);
    println!("cantilever: linear tip angle {ang_lin:.1} deg, length {:+.2} %, volume {:+.2} %", 100.0 * dl_lin, 100.0 * dv_lin);
    println!("cantilever: corotational tip angle {ang_cr:.1} deg, length {:+.2} %, volume {:+.2} % ({newton} Newton iterations in {steps} load steps)", 100.0 * dl_cr, 100.0 * dv_cr);
    assert!(ang_cr > 45.0, "corotational tip angle {ang_cr}");
    assert!(dl_cr.abs() < 0.02 && dv_cr.abs() < 0.02, "corotational length {dl_cr} volume {dv_cr}");
    assert!(dl_lin.abs() > 0.02 || dv_lin.abs() > 0.02, "linear should not keep length/volume: {dl_lin} {dv_lin}");
}

#[test]
fn newton_converges_quadratically_on_the_neo_hookean_beam() {
    let body = boxed([0.0; 3], [1.0; 3], 1.0, 3);
    let mut sim = Simulation::new(body, Material::default()).unwrap();
    let fixed = sim.nodes_in_box([0.0, 0.0, 0.0], [0.0, 1.0, 1.0]);
    sim.fix_nodes(&fixed, [true; 3], [0.0; 3]).unwrap();
    // Full benchmark gravity: tip deflection ~28 % of the length (geometrically nonlinear).
    sim.set_gravity([0.0, 0.0, -9.81]).unwrap();
    sim.set_solver(SolverParams { basis: Basis::Multigrid, tolerance: 1e-13, max_iterations: 2000, ..Default::default() }).unwrap();
    sim.set_law(Law::NeoHookean);
    sim.set_newton_params(NewtonParams { tolerance: 1e-10, max_iterations: 30, line_search: true }).unwrap();
    let info = sim.solve_static().unwrap();
    let r = &info.newton_residuals;
    println!("neo-hookean Newton residuals: {}", r.iter().map(|x| format!("{x:.3e}")).collect::<Vec<_>>().join(", "));
    assert_eq!(info.inverted_cells, 0);
    // Quadratic: some step in the asymptotic range has log r_{k+1} / log r_k ≥ 1.7.
    let mut best: f64 = 0.0;
    for w in r.windows(2) {
        if w[0] < 1e-2 && w[1] > 1e-14 {
            best = best.max(w[1].ln() / w[0].ln());
        }
    }
    assert!(best > 1.7, "no quadratic step in {r:?} (best order {best})");
    // Much larger than linear would say? At least differs (nonlinear).
    assert!(info.newton_iterations >= 3);
}

#[test]
fn neo_hookean_reports_inverted_cells_without_nan() {
    // A thin slab crushed by a huge point load: cells invert; no NaN, a clear error or report.
    let body = boxed([0.0; 3], [1.0, 1.0, 0.25], 1.0, 3);
    let mut sim = Simulation::new(body, Material { young: 1e3, poisson: 0.3, density: 1000.0, ..Default::default() }).unwrap();
    let fixed = sim.nodes_in_box([0.0; 3], [1.0, 1.0, 0.0]);
    sim.fix_nodes(&fixed, [true; 3], [0.0; 3]).unwrap();
    sim.add_force([0.5, 0.5, 0.25], [0.0, 0.0, -1e5]).unwrap();
    sim.set_law(Law::NeoHookean);
    sim.set_newton_params(NewtonParams { tolerance: 1e-8, max_iterations: 8, line_search: true }).unwrap();
    match sim.solve_static() {
        Ok(info) => println!("crushed slab converged, {} inverted cells", info.inverted_cells),
        Err(e) => {
            let msg = e.to_string();
            println!("crushed slab: {msg}");
            assert!(matches!(e, SimulationError::NewtonNoConvergence { .. }), "{msg}");
            assert!(msg.contains("inverted cells"));
        }
    }
    assert!(sim.displacement().iter().all(|v| v.is_finite()));
    // Dynamics: a step that inverts more than 1 % of the cells is retried in substeps
    // and, when they invert them too, refused with the reason (the state kept, finite).
    sim.reset();
    let mut refused = None;
    for k in 0..20 {
        match sim.step(0.01) {
            Ok(s) => assert!(s.relative_residual.is_finite()),
            Err(e) => {
                refused = Some(k);
                assert!(matches!(e, SimulationError::StepFailed { substeps: 16, .. }), "{e}");
                assert!(e.to_string().contains("cells inverted"), "{e}");
                break;
            }
        }
    }
    assert!(refused.is_some(), "a 1e5 N point load on a 1 kPa slab inverts cells");
    assert!(sim.displacement().iter().all(|v| v.is_finite()));
    // Allowed to invert (and to stop at the cap), the dynamics through inversion stays finite.
    sim.reset();
    sim.solver.max_inverted_fraction = 1.0;
    sim.solver.retry_residual = f64::INFINITY;
    for _ in 0..20 {
        let s = sim.step(0.01).unwrap();
        assert!(s.relative_residual.is_finite());
    }
    assert!(sim.displacement().iter().all(|v| v.is_finite()));
    println!("after 20 steps: {} inverted cells", sim.inverted_cells());
}

#[test]
fn every_basis_solves_the_corotational_step() {
    let body = boxed([0.0; 3], [0.4, 0.1, 0.1], 0.4, 4);
    let mut results = vec![];
    for basis in [Basis::Nodal, Basis::Jacobi, Basis::Hierarchical, Basis::Bpx, Basis::Multigrid] {
        for mode in [TangentPreconditioner::Rebuild, TangentPreconditioner::Corotated] {
            let mut sim = Simulation::new(body.clone(), Material { young: 1e5, rayleigh_mass: 1.0, ..Default::default() }).unwrap();
            let fixed = sim.nodes_in_box([0.0; 3], [0.0, 0.1, 0.1]);
            sim.fix_nodes(&fixed, [true; 3], [0.0; 3]).unwrap();
            sim.set_gravity([0.0, 0.0, -9.81]).unwrap();
            sim.set_law(Law::Corotational);
            sim.set_tangent_preconditioner(mode);
            sim.set_solver(SolverParams { basis, tolerance: 1e-10, max_iterations: 5000, ..Default::default() }).unwrap();
            for _ in 0..10 {
                assert!(sim.step(0.01).unwrap().converged);
            }
            results.push(sim.displacement().to_vec());
        }
    }
    for r in &results[1..] {
        let d: f64 = r.iter().zip(&results[0]).map(|(a, b)| (a - b).powi(2)).sum::<f64>().sqrt();
        let n: f64 = results[0].iter().map(|a| a * a).sum::<f64>().sqrt();
        assert!(d / n < 1e-7, "bases disagree: {}", d / n);
    }
}

#[path = "support/liver.rs"]
mod support_liver;

/// The liver body at `level` (panics when `data/liver-smooth.obj` is missing: the checks
/// below need it and must not pass without it).
fn liver(level: u32) -> Arc<Body> {
    let (v, f) = support_liver::liver_surface();
    let (m, rep) = TriMesh::new(v, &f).unwrap();
    Arc::new(Body::new(FillSource::Mesh(m, rep), &BodyParams { max_level: level, ..Default::default() }).unwrap())
}

/// A liver scene: left end fixed, gravity, a stiff spring pulling a right-hand surface
/// vertex 5 cm up and out.
fn liver_scene(body: Arc<Body>, law: Law, basis: Basis) -> Simulation {
    let mut sim = Simulation::new(body.clone(), Material { young: 3e4, poisson: 0.45, density: 1070.0, rayleigh_stiffness: 0.01, rayleigh_mass: 1.0 }).unwrap();
    let (lo, hi) = body.surface.bounding_box();
    let xcut = lo[0] + 0.15 * (hi[0] - lo[0]);
    let fixed = sim.nodes_in_box([lo[0] - 1.0, lo[1] - 1.0, lo[2] - 1.0], [xcut, hi[1] + 1.0, hi[2] + 1.0]);
    sim.fix_nodes(&fixed, [true; 3], [0.0; 3]).unwrap();
    sim.set_gravity([0.0, 0.0, -9.81]).unwrap();
    let verts = &body.surface.vertices;
    let far = (0..verts.len()).max_by(|&i, &j| verts[i][0].partial_cmp(&verts[j][0]).unwrap()).unwrap();
    let p = verts[far];
    sim.add_surface_spring(far, [p[0] + 0.05, p[1], p[2] + 0.05], 200.0).unwrap();
    sim.set_law(law);
    sim.set_solver(SolverParams { basis, tolerance: 1e-3, max_iterations: 200, ..Default::default() }).unwrap();
    sim
}

/// 10 000 corotational steps, each to a relative residual of 1e-3, Nmax 4 (`LIVER_10K_LEVEL`
/// for another level). Ignored by default: it takes 4–5 minutes on 2 shared cores; run it
/// with `cargo test --release -p octoflex-core --test large_deformations -- --ignored liver_10000`.
/// The total energy fluctuates by a few percent between the 1000-step samples (cells
/// inverted under the spring anchor), so only the overall decay is asserted, not
/// monotonicity.
#[test]
#[ignore]
fn liver_10000_corotational_steps_stay_finite_and_energy_decays() {
    let level: u32 = std::env::var("LIVER_10K_LEVEL").map(|s| s.parse().unwrap()).unwrap_or(4);
    let body = liver(level);
    let mut sim = liver_scene(body, Law::Corotational, Basis::Multigrid);
    let total = |sim: &Simulation| sim.energies().iter().sum::<f64>();
    let e_start = total(&sim);
    let t0 = std::time::Instant::now();
    let mut samples = vec![];
    let mut peak_kin: f64 = 0.0;
    let mut iters = 0;
    if let Ok(m) = std::env::var("LIVER_MODE") {
        sim.set_tangent_preconditioner(TangentPreconditioner::parse(&m).unwrap());
    }
    for k in 0..10_000 {
        let s = match sim.step(0.01) {
            Ok(s) => s,
            Err(e) => {
                let f = sim.elastic_force();
                let bad = f.iter().filter(|v| !v.is_finite()).count();
                panic!("step {k}: {e}; inverted {}, non-finite force entries {bad}, energies {:?}, max |u| {}", sim.inverted_cells(), sim.energies(), max_abs(sim.displacement()));
            }
        };
        iters += s.iterations;
        let e = sim.energies();
        peak_kin = peak_kin.max(e[0]);
        if k % 1000 == 999 {
            samples.push(total(&sim));
        }
    }
    let e = sim.energies();
    println!(
        "liver Nmax {level}, {} cells, 10000 corotational steps in {:.1} s ({:.0} steps/s, {:.1} CG it/step): total energy every 1000 steps {:?}; kinetic peak {:.3e} J, final {:.3e} J; {} inverted cells",
        sim.body().octree.fine_cells(),
        t0.elapsed().as_secs_f64(),
        1e4 / t0.elapsed().as_secs_f64(),
        iters as f64 / 1e4,
        samples.iter().map(|x| format!("{x:.6e}")).collect::<Vec<_>>(),
        peak_kin,
        e[0],
        sim.inverted_cells()
    );
    assert!(sim.displacement().iter().all(|v| v.is_finite()));
    // 5 % of the peak: the measured end is 0.5 % (5.7e-5 of 1.2e-2 J), and round-off changes
    // of the inexact (10-iteration) steps moved it up to 2.5 % in one variant: the check is
    // that the motion dies out, with margin for other CPUs' SIMD paths.
    assert!(e[0] < 5e-2 * peak_kin.max(1e-300), "kinetic energy must decay: {} of peak {}", e[0], peak_kin);
    let e_end = total(&sim);
    assert!(e_end < 0.5 * e_start, "damping must dissipate: total energy {e_start} at rest -> {e_end}");
}

/// The liver check in CI, shortened: the liver at Nmax 5 (5 594 cells, 21 375 DOFs)
/// dropped under gravity with a fixed region and a large spring pull, solved as the
/// viewer's real-time loop does (relative residual 1e-2, at most 10 multigrid-CG
/// iterations, the default `corotated` preconditioner), for `LIVER_CI_STEPS`
/// (default 1 000) corotational steps: every energy stays finite, the kinetic energy decays
/// to below 5 % of its peak and damping dissipates more than half the initial energy.
/// The full 10 000 steps: `LIVER_CI_STEPS=10000`; a fixed budget of 3 iterations per step:
/// `LIVER_CI_ITERATIONS=3 LIVER_CI_TOL=0`.
#[test]
fn liver_nmax5_real_time_steps_stay_finite_and_energy_decays() {
    let body = liver(5);
    let mut sim = liver_scene(body, Law::Corotational, Basis::Multigrid);
    let budget: usize = std::env::var("LIVER_CI_ITERATIONS").map(|s| s.parse().unwrap()).unwrap_or(10);
    let tolerance: f64 = std::env::var("LIVER_CI_TOL").map(|s| s.parse().unwrap()).unwrap_or(1e-2);
    sim.set_solver(SolverParams { basis: Basis::Multigrid, tolerance, max_iterations: budget, ..Default::default() }).unwrap();
    if let Ok(m) = std::env::var("LIVER_CI_MODE") {
        sim.set_tangent_preconditioner(TangentPreconditioner::parse(&m).unwrap());
    }
    let steps: usize = std::env::var("LIVER_CI_STEPS").map(|s| s.parse().unwrap()).unwrap_or(1000);
    let total = |sim: &Simulation| sim.energies().iter().sum::<f64>();
    let e_start = total(&sim);
    let t0 = std::time::Instant::now();
    let mut peak_kin: f64 = 0.0;
    let mut samples = vec![];
    let mut iters = 0;
    for k in 0..steps {
        iters += sim.step(0.01).unwrap_or_else(|e| panic!("step {k}: {e}")).iterations;
        let e = sim.energies();
        assert!(e.iter().all(|v| v.is_finite()), "step {k}: energies {e:?}");
        peak_kin = peak_kin.max(e[0]);
        if k % 100 == 99 {
            samples.push(total(&sim));
        }
    }
    let e = sim.energies();
    println!(
        "liver Nmax 5, {steps} corotational steps (tol {tolerance:e}, at most {budget} its, {}) in {:.1} s ({:.0} steps/s, {:.1} its/step): total energy every 100 steps {:?}; kinetic peak {:.3e} J, final {:.3e} J; {} inverted cells",
        sim.tangent_preconditioner().name(),
        t0.elapsed().as_secs_f64(),
        steps as f64 / t0.elapsed().as_secs_f64(),
        iters as f64 / steps as f64,
        samples.iter().map(|x| format!("{x:.4e}")).collect::<Vec<_>>(),
        peak_kin,
        e[0],
        sim.inverted_cells()
    );
    assert!(sim.displacement().iter().all(|v| v.is_finite()));
    // 5 % of the peak: the measured end is 0.5 % (5.7e-5 of 1.2e-2 J), and round-off changes
    // of the inexact (10-iteration) steps moved it up to 2.5 % in one variant: the check is
    // that the motion dies out, with margin for other CPUs' SIMD paths.
    assert!(e[0] < 5e-2 * peak_kin.max(1e-300), "kinetic energy must decay: {} of peak {}", e[0], peak_kin);
    let e_end = total(&sim);
    assert!(e_end < 0.5 * e_start, "damping must dissipate: total energy {e_start} at rest -> {e_end}");
}

/// Timing of liver steps (run with `--ignored --nocapture`): linear vs corotational with
/// each tangent preconditioner, every step to the same relative residual.
#[test]
#[ignore]
fn liver_step_timing() {
    let level: u32 = std::env::var("LIVER_LEVEL").map(|s| s.parse().unwrap()).unwrap_or(5);
    let steps: usize = std::env::var("LIVER_STEPS").map(|s| s.parse().unwrap()).unwrap_or(60);
    let tol: f64 = std::env::var("LIVER_TOL").map(|s| s.parse().unwrap()).unwrap_or(1e-3);
    let body = liver(level);
    let mut base = 0.0;
    for (law, mode) in [(Law::Linear, TangentPreconditioner::Corotated), (Law::Corotational, TangentPreconditioner::Rebuild), (Law::Corotational, TangentPreconditioner::Corotated)] {
        let mut sim = liver_scene(body.clone(), law, Basis::Multigrid);
        sim.set_tangent_preconditioner(mode);
        sim.set_solver(SolverParams { basis: Basis::Multigrid, tolerance: tol, max_iterations: 500, ..Default::default() }).unwrap();
        sim.step(0.01).unwrap();
        let t0 = std::time::Instant::now();
        let (mut it, mut setup) = (0, 0.0);
        for _ in 0..steps {
            let s = sim.step(0.01).unwrap();
            it += s.iterations;
            setup += s.preconditioner_setup;
        }
        let ms = 1e3 * t0.elapsed().as_secs_f64() / steps as f64;
        if law == Law::Linear {
            base = ms;
        }
        println!("Nmax {level} {} cells {} {}: {ms:.2} ms/step ({:.2}x linear), {:.1} CG it/step, setup {:.2} ms/step", sim.body().octree.fine_cells(), law.name(), mode.name(), ms / base, it as f64 / steps as f64, 1e3 * setup / steps as f64);
    }
}

/// `corotated` (the default tangent preconditioner) on a cantilever bent into a quarter
/// circle (cell rotations from 0 to 90° along it): one implicit step to 1e-8 needs about
/// the iterations of the hierarchy rebuilt from the rotated tangent.
#[test]
fn corotated_levels_precondition_a_bent_beam_like_the_rebuilt_hierarchy() {
    let (len, a, level) = (0.4, 0.1, 5);
    let body = boxed([0.0; 3], [len, a, a], len, level);
    let rho = len / std::f64::consts::FRAC_PI_2;
    let n = body.node_count();
    let mut u = vec![0.0; 3 * n];
    for i in 0..n {
        let p = body.node_position(i);
        let (phi, r) = (p[0] / rho, rho + (p[2] - 0.5 * a));
        u[3 * i] = r * phi.sin() - p[0];
        u[3 * i + 2] = 0.5 * a - rho + r * phi.cos() - p[2];
    }
    let mut iterations = vec![];
    for mode in [TangentPreconditioner::Rebuild, TangentPreconditioner::Corotated] {
        let mut sim = Simulation::new(body.clone(), Material { young: 1e5, poisson: 0.3, density: 1000.0, ..Default::default() }).unwrap();
        let fixed = sim.nodes_in_box([0.0; 3], [0.0, a, a]);
        sim.fix_nodes(&fixed, [true; 3], [0.0; 3]).unwrap();
        sim.set_gravity([0.0, 0.0, -9.81]).unwrap();
        sim.set_law(Law::Corotational);
        sim.set_tangent_preconditioner(mode);
        sim.set_solver(SolverParams { basis: Basis::Multigrid, tolerance: 1e-8, max_iterations: 500, ..Default::default() }).unwrap();
        sim.set_state(&u, &vec![0.0; 3 * n], 0.0).unwrap();
        let info = sim.step(0.01).unwrap();
        assert!(info.converged, "{mode:?}");
        iterations.push(info.iterations);
    }
    println!("bent beam, CG iterations to 1e-8: rebuild {}, corotated {}", iterations[0], iterations[1]);
    let (rebuild, corotated) = (iterations[0], iterations[1]);
    assert!(corotated <= rebuild + rebuild / 4 + 1, "corotated {corotated} vs rebuild {rebuild}");
}

/// The corotated coarsest level is refactorised by a task that the first V-cycle waits
/// for: with one thread the waiting thread runs the task itself, with two the other thread
/// takes it. Both give the same bits, like a refresh done before the solve.
#[test]
fn overlapped_coarsest_refresh_gives_the_same_bits_with_one_or_two_threads() {
    let body = sphere_body(5);
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let mut sim = Simulation::new(body.clone(), Material { young: 2e4, poisson: 0.45, density: 1000.0, rayleigh_stiffness: 0.01, rayleigh_mass: 0.1 }).unwrap();
            let fixed = sim.nodes_in_box([0.0; 3], [0.3, 1.0, 1.0]);
            sim.fix_nodes(&fixed, [true; 3], [0.0; 3]).unwrap();
            sim.set_gravity([0.0, 0.0, -9.81]).unwrap();
            sim.set_law(Law::Corotational);
            assert_eq!(sim.tangent_preconditioner(), TangentPreconditioner::Corotated, "the default");
            sim.set_solver(SolverParams { basis: Basis::Multigrid, tolerance: 0.0, max_iterations: 3, ..Default::default() }).unwrap();
            for _ in 0..15 {
                sim.step(0.01).unwrap();
            }
            sim.displacement().to_vec()
        })
    };
    let (one, two) = (run(1), run(2));
    assert!(one.iter().any(|&x| x.abs() > 1e-4), "the body moved");
    assert!(one.iter().zip(&two).all(|(a, b)| a.to_bits() == b.to_bits()), "1 and 2 threads differ");
}

/// Worst step error (of `Δv`, against the step solved to 1e-11 from the same state) over
/// dynamic steps 3 to `steps` (the first two have no full history) of a sphere fixed on
/// one side, pulled hard on the other, at a fixed budget of 2 CG iterations with
/// `history` earlier velocity changes in the start.
fn worst_step_error(law: Law, history: usize, steps: usize) -> f64 {
    let body = sphere_body(4);
    let scene = || {
        let mut sim = Simulation::new(body.clone(), Material { young: 1e4, poisson: 0.45, density: 1000.0, rayleigh_stiffness: 0.01, rayleigh_mass: 0.1 }).unwrap();
        let fixed = sim.nodes_in_box([0.0; 3], [0.2, 1.0, 1.0]);
        sim.fix_nodes(&fixed, [true; 3], [0.0; 3]).unwrap();
        sim.set_gravity([0.0, 0.0, -9.81]).unwrap();
        sim.add_force([0.85, 0.5, 0.5], [0.0, 20.0, -60.0]).unwrap();
        sim.set_law(law);
        sim
    };
    let mut sim = scene();
    sim.set_solver(SolverParams { basis: Basis::Multigrid, tolerance: 0.0, max_iterations: 2, warm_start_history: history, ..Default::default() }).unwrap();
    let mut reference = scene();
    reference.set_solver(SolverParams { basis: Basis::Multigrid, tolerance: 1e-11, max_iterations: 500, ..Default::default() }).unwrap();
    let mut worst: f64 = 0.0;
    for step in 0..steps {
        reference.set_state(sim.displacement(), sim.velocity(), sim.time()).unwrap();
        reference.step(0.01).unwrap();
        let v0 = sim.velocity().to_vec();
        sim.step(0.01).unwrap();
        let (mut num, mut den) = (0.0, 0.0);
        for i in 0..v0.len() {
            let (d, dr) = (sim.velocity()[i] - v0[i], reference.velocity()[i] - v0[i]);
            num += (d - dr) * (d - dr);
            den += dr * dr;
        }
        if step >= 2 {
            worst = worst.max((num / den).sqrt());
        }
    }
    assert!(sim.displacement().iter().any(|x| x.abs() > 1e-3), "the body moved");
    worst
}

/// Starting CG from the energy-optimal combination of the last two steps' velocity changes
/// (the default) instead of the last one lowers the step error at a fixed
/// budget, for the linear and the corotational law.
#[test]
fn warm_start_history_lowers_the_step_error_at_a_fixed_budget() {
    for law in [Law::Linear, Law::Corotational] {
        let plain = worst_step_error(law, 0, 12);
        let combined = worst_step_error(law, 2, 12);
        println!("{}: worst step error after 2 CG iterations, last Δv as the start {:.3} %, best combination of the last 2 {:.3} %", law.name(), 100.0 * plain, 100.0 * combined);
        assert!(combined < 0.8 * plain, "{}: {combined} vs {plain}", law.name());
    }
    assert_eq!(SolverParams::default().warm_start_history, 2);
    let mut sim = Simulation::new(sphere_body(3), Material::default()).unwrap();
    let err = sim.set_solver(SolverParams { warm_start_history: 9, ..Default::default() }).unwrap_err();
    assert!(err.to_string().contains("at most 8"), "{err}");
}
