//! Profiles the matrix-free operator application per body size, tile size and thread
//! count: `cargo run --release -p octoflex-core --example matrix_free_profile`
//! (`ONLY=liver` for some bodies, `VARIANTS=layout` for the slab/tile sweep, `REPEATS=n`).
//! Times are the best of `REPEATS` applications (after a warm-up), in microseconds.
use octoflex_core::*;
use std::time::Instant;

#[path = "../../tests/support/liver.rs"]
mod support_liver;

fn best_of(repeats: usize, mut f: impl FnMut()) -> f64 {
    f();
    let mut best = f64::INFINITY;
    for _ in 0..repeats {
        let t = Instant::now();
        f();
        best = best.min(t.elapsed().as_secs_f64());
    }
    best
}

fn main() {
    let repeats: usize = std::env::var("REPEATS").ok().and_then(|s| s.parse().ok()).unwrap_or(200);
    let mut bodies: Vec<(String, Body)> = Vec::new();
    for level in [3u32, 4, 5, 6] {
        let p = BodyParams { max_level: level, root: Some(RootCube { origin: [0.0; 3], size: 1.0 }), ..Default::default() };
        bodies.push((format!("cube {}^3", 1 << level), Body::new(FillSource::Box { lo: [0.0; 3], hi: [1.0; 3] }, &p).unwrap()));
    }
    let (v, f) = support_liver::liver_surface();
    for level in [4u32, 5, 6] {
        let (m, rep) = TriMesh::new(v.clone(), &f).unwrap();
        bodies.push((format!("liver {level}"), Body::new(FillSource::Mesh(m, rep), &BodyParams { max_level: level, ..Default::default() }).unwrap()));
    }
    let only: Option<String> = std::env::var("ONLY").ok();
    let mat = Material { young: 1e5, poisson: 0.3, density: 1000.0, ..Default::default() };
    let variants: Vec<(String, MatrixFreeParams)> = match std::env::var("VARIANTS").as_deref() {
        Ok("layout") => {
            let mut v = vec![];
            for slabs in [16, 32, 64] {
                for column_tile_log2 in [1, 2, 3] {
                    v.push((format!("S{slabs} t{column_tile_log2}"), MatrixFreeParams { slabs, column_tile_log2, ..Default::default() }));
                }
            }
            v
        }
        _ => vec![
            ("default".into(), MatrixFreeParams::default()),
            ("parallel".into(), MatrixFreeParams { sequential_below_cells: 0, ..Default::default() }),
            ("sequential".into(), MatrixFreeParams { sequential_below_cells: usize::MAX, ..Default::default() }),
        ],
    };
    // Rounds of every variant in turn, the best of each kept: on a shared machine the
    // minimum over interleaved rounds compares the variants under the same conditions.
    let rounds: usize = std::env::var("ROUNDS").ok().and_then(|s| s.parse().ok()).unwrap_or(10);
    println!("body | cells | caller | layout | slabs per phase | best us | GFLOP/s (model 1200/cell)");
    for (name, body) in &bodies {
        if only.as_ref().is_some_and(|o| !name.contains(o.as_str())) {
            continue;
        }
        let x: Vec<f64> = (0..3 * body.node_count()).map(|i| ((i * 7919) % 1000) as f64 * 1e-3 - 0.5).collect();
        let mut y = vec![0.0; x.len()];
        let new: Vec<MatrixFreeOperator> = variants.iter().map(|(_, p)| MatrixFreeOperator::with_params(body, &mat, p)).collect();
        let mut labels: Vec<(String, String)> = Vec::new();
        for ((l, _), op) in variants.iter().zip(&new) {
            labels.push((l.clone(), format!("{:?} axis {}", op.slabs_per_phase(), op.slab_axis())));
        }
        let mut best = vec![[f64::INFINITY; 2]; labels.len()];
        for _ in 0..rounds {
            for (k, b) in best.iter_mut().enumerate() {
                let apply = |y: &mut Vec<f64>| new[k].apply_combined(1e-4, 1.0, &x, y);
                // From the main thread (as Python calls it) and from inside the pool (as CG runs).
                b[0] = b[0].min(best_of(repeats, || apply(&mut y)));
                b[1] = b[1].min(best_of(repeats, || rayon::scope(|_| apply(&mut y))));
            }
        }
        let flops = new[0].flops_per_apply();
        for ((label, slabs), b) in labels.iter().zip(&best) {
            for (caller, t) in [("main", b[0]), ("pool", b[1])] {
                println!("{name} | {} | {caller} | {label} | {slabs} | {:.1} | {:.1}", new[0].cells(), t * 1e6, flops / t / 1e9);
            }
        }
    }
}
