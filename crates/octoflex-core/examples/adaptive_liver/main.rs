//! Uniform against adaptive leaves on the pulled liver (the scene of `octoflex bench
//! adaptive`), every step to the same CG relative residual:
//! `cargo run --release -p octoflex-core --example adaptive_liver -- [LEVEL] [STEPS] [LAW] [TOL]
//! [MODE]` (defaults 6, 100, corotational, 1e-3, corotated: the adaptive run's tangent
//! preconditioner). Prints DOFs, milliseconds per step and the
//! largest surface difference relative to the largest displacement.

use octoflex_core::*;
use std::sync::Arc;
use std::time::Instant;

#[path = "../../tests/support/liver.rs"]
mod support_liver;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let level: u32 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(6);
    let steps: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(100);
    let law = args.get(3).and_then(|s| Law::parse(s)).unwrap_or(Law::Corotational);
    let tol: f64 = args.get(4).and_then(|s| s.parse().ok()).unwrap_or(1e-3);
    let mode = args.get(5).and_then(|s| TangentPreconditioner::parse(s)).unwrap_or(TangentPreconditioner::Corotated);
    let (v, f) = support_liver::liver_surface();
    let (m, rep) = TriMesh::new(v.clone(), &f).unwrap();
    let body = Arc::new(Body::new(FillSource::Mesh(m, rep), &BodyParams { max_level: level, ..Default::default() }).unwrap());
    let (lo, hi) = body.surface.bounding_box();
    let tip = (0..v.len()).max_by(|&i, &j| v[i][0].total_cmp(&v[j][0])).unwrap();
    let make = |adaptive: bool| {
        let mut sim = Simulation::new(body.clone(), Material { young: 1e4, poisson: 0.45, density: 1000.0, rayleigh_stiffness: 0.01, rayleigh_mass: 0.1 }).unwrap();
        sim.set_law(law);
        if adaptive {
            sim.set_tangent_preconditioner(mode);
        }
        sim.set_solver(SolverParams { basis: Basis::Multigrid, tolerance: tol, max_iterations: 500, ..Default::default() }).unwrap();
        if adaptive {
            sim.set_adaptive(Some(AdaptParams::for_body(level, body.cell_size(level)))).unwrap();
        }
        sim.fix_box([lo[0] - 1.0, lo[1] - 1.0, lo[2] - 1.0], [lo[0] + 0.15 * (hi[0] - lo[0]), hi[1] + 1.0, hi[2] + 1.0], [true; 3], [0.0; 3], false).unwrap();
        let p = v[tip];
        sim.add_spring(p, [p[0], p[1], p[2] - 0.03], 20.0).unwrap();
        sim
    };
    let t0 = Instant::now();
    if std::env::var_os("APPLY").is_some() {
        for adaptive in [false, true] {
            let sim = make(adaptive);
            let x: Vec<f64> = (0..sim.dofs()).map(|i| (i as f64 * 0.37).sin()).collect();
            let mut y = vec![0.0; x.len()];
            let t = Instant::now();
            for _ in 0..20 {
                sim.apply_stiffness(&x, &mut y);
            }
            println!("adaptive {adaptive}: {} DOFs, {} cells, apply {:.3} ms", sim.dofs(), sim.discretization().cells().len(), 1e3 * t.elapsed().as_secs_f64() / 20.0);
        }
        return;
    }
    let mut uni = make(false);
    let mut ad = make(true);
    println!("set-up {:.2} s; uniform {} DOFs, adaptive {} DOFs after set-up", t0.elapsed().as_secs_f64(), uni.dofs(), ad.dofs());
    let (mut tu, mut ta, mut max_d, mut max_u, mut dofs, mut itu, mut ita) = (0.0, 0.0, 0.0f64, 0.0f64, 0usize, 0usize, 0usize);
    let (mut adapt_t, mut setup_t, mut cg_t, mut forces_t) = (0.0, 0.0, 0.0, 0.0);
    for s in 0..steps {
        let t = Instant::now();
        if std::env::var_os("ONLY_ADAPTIVE").is_none() {
            itu += uni.step(0.01).unwrap().iterations;
        }
        tu += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let ia = ad.step(0.01).unwrap();
        ta += t.elapsed().as_secs_f64();
        ita += ia.iterations;
        adapt_t += ia.adapt.as_ref().map_or(0.0, |a| a.wall_time);
        setup_t += ia.preconditioner_setup;
        cg_t += ia.phases.cg;
        forces_t += ia.phases.forces;
        dofs += ia.dofs;
        let (su, sa) = (uni.deformed_surface(), ad.deformed_surface());
        for ((a, b), r) in su.iter().zip(&sa).zip(&body.surface.vertices) {
            max_u = max_u.max(((a[0] - r[0]).powi(2) + (a[1] - r[1]).powi(2) + (a[2] - r[2]).powi(2)).sqrt());
            max_d = max_d.max(((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt());
        }
        if s % 25 == 0 {
            eprintln!("step {s}: adaptive {} DOFs, {} leaves", ia.dofs, ad.discretization().cells().len());
        }
    }
    println!(
        "liver Nmax {level} {}: uniform {} DOFs {:.2} ms/step ({:.1} its), adaptive mean {} DOFs {:.2} ms/step ({:.1} its): {:.2}x faster, max surface difference {:.2} % of the max displacement {:.1} mm",
        law.name(), uni.dofs(), 1e3 * tu / steps as f64, itu as f64 / steps as f64, dofs / steps, 1e3 * ta / steps as f64, ita as f64 / steps as f64, tu / ta, 100.0 * max_d / max_u, 1e3 * max_u
    );
    let per = |t: f64| 1e3 * t / steps as f64;
    println!("adaptive per step: adaptation {:.2} ms, preconditioner set-up {:.2} ms, forces {:.2} ms, CG {:.2} ms", per(adapt_t), per(setup_t), per(forces_t), per(cg_t));
}
