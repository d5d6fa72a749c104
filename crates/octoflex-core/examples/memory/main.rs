//! Peak memory of a corotational liver simulation against its fine cells:
//! `cargo run --release -p octoflex-core --example memory -- [LEVEL] [STEPS] [adaptive]`
//! (defaults 7 and 5). Builds the liver body at Nmax `LEVEL` (`OCTOFLEX_LIVER` or the
//! repository's liver), the realtime scene (fixed at its low-x end, gravity, a spring at
//! the tip), runs `STEPS` implicit steps (multigrid, relative residual 1e-3) and prints the
//! process's peak resident memory (`VmHWM`), the resident memory after the steps, and both
//! per fine cell, with the bytes each part of the simulation reports holding.

use octoflex_core::*;
use std::sync::Arc;

#[path = "../../tests/support/liver.rs"]
mod support_liver;

fn status_kib(field: &str) -> u64 {
    let s = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    s.lines().find(|l| l.starts_with(field)).and_then(|l| l.split_whitespace().nth(1)).and_then(|v| v.parse().ok()).unwrap_or(0)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let level: u32 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(7);
    let steps: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(5);
    let adaptive = args.iter().any(|a| a == "adaptive");
    let path = support_liver::liver_path();
    let (v, f) = support_liver::read_obj(&path, 0.01);
    let base = status_kib("VmRSS:");
    let (m, rep) = TriMesh::new(v, &f).unwrap();
    let body = Arc::new(Body::new(FillSource::Mesh(m, rep), &BodyParams { max_level: level, ..Default::default() }).unwrap());
    let after_body = status_kib("VmRSS:");
    let cells = body.octree.fine_cells();
    let mut sim = Simulation::new(body.clone(), Material { young: 1e4, poisson: 0.45, density: 1000.0, rayleigh_stiffness: 0.01, rayleigh_mass: 0.1 }).unwrap();
    sim.set_solver(SolverParams { basis: Basis::Multigrid, tolerance: 1e-3, max_iterations: 200, ..Default::default() }).unwrap();
    if adaptive {
        sim.set_adaptive(Some(AdaptParams::for_body(level, body.cell_size(level)))).unwrap();
    }
    let (lo, hi) = body.surface.bounding_box();
    let xcut = lo[0] + 0.15 * (hi[0] - lo[0]);
    sim.fix_box([lo[0] - 1.0, lo[1] - 1.0, lo[2] - 1.0], [xcut, hi[1] + 1.0, hi[2] + 1.0], [true; 3], [0.0; 3], false).unwrap();
    sim.set_gravity([0.0, 0.0, -9.81]).unwrap();
    let verts = &body.surface.vertices;
    let tip = (0..verts.len()).max_by(|&i, &j| verts[i][0].total_cmp(&verts[j][0])).unwrap();
    let t = verts[tip];
    sim.add_surface_spring(tip, [t[0] + 0.02, t[1], t[2] + 0.02], 50.0).unwrap();
    let t0 = std::time::Instant::now();
    let mut its = 0;
    for _ in 0..steps {
        its += sim.step(0.01).unwrap().iterations;
    }
    let ms = 1e3 * t0.elapsed().as_secs_f64() / steps as f64;
    let (peak, now) = (status_kib("VmHWM:"), status_kib("VmRSS:"));
    let kib = |x: u64| x as f64 / 1024.0;
    println!("liver Nmax {level}{}: {cells} fine cells, {} DOFs, {steps} corotational steps, {:.1} CG iterations, {ms:.1} ms per step", if adaptive { " (adaptive leaves)" } else { "" }, sim.dofs(), its as f64 / steps as f64);
    println!("resident memory: {:.1} MiB before the body, {:.1} MiB with the body, {:.1} MiB after the steps, peak {:.1} MiB", kib(base), kib(after_body), kib(now), kib(peak));
    println!("per fine cell: peak {:.0} B, after the steps {:.0} B", 1024.0 * peak as f64 / cells as f64, 1024.0 * now as f64 / cells as f64);
    println!("held: operators {:.1} MiB, preconditioner {:.1} MiB, matrix-free {:.1} MiB, discretization {:.1} MiB", sim.operators().bytes() as f64 / 1048576.0, sim.preconditioner_bytes() as f64 / 1048576.0, sim.matrix_free_bytes() as f64 / 1048576.0, sim.discretization().bytes() as f64 / 1048576.0);
}
