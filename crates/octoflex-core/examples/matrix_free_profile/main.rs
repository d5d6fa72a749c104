//! Profiles the matrix-free operator application per body size, tile size and thread
//! count: `cargo run --release -p octoflex-core --example matrix_free_profile`
//! (`ONLY=liver` for some bodies, `VARIANTS=layout` for the slab/tile sweep, `REPEATS=n`).
//! Times are the best of `REPEATS` applications (after a warm-up), in microseconds.
mod old_layout;

use octoflex_core::*;
use std::time::Instant;

const LIVER: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data/liver-smooth.obj");

fn read_obj(path: &str) -> Option<(Vec<[f64; 3]>, Vec<[i64; 3]>)> {
    let text = std::fs::read_to_string(path).ok()?;
    let (mut v, mut f) = (Vec::new(), Vec::new());
    for line in text.lines() {
        let mut it = line.split_whitespace();
        match it.next() {
            Some("v") => {
                let p: Vec<f64> = it.take(3).map(|s| s.parse().unwrap()).collect();
                v.push([p[0] * 0.01, p[1] * 0.01, p[2] * 0.01]);
            }
            Some("f") => {
                let idx: Vec<i64> = it.map(|s| s.split('/').next().unwrap().parse::<i64>().unwrap() - 1).collect();
                for k in 1..idx.len() - 1 {
                    f.push([idx[0], idx[k], idx[k + 1]]);
                }
            }
            _ => {}
        }
    }
    Some((v, f))
}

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
    let path = std::env::var("OCTOFLEX_LIVER").unwrap_or_else(|_| LIVER.to_string());
    if let Some((v, f)) = read_obj(&path) {
        for level in [4u32, 5, 6] {
            let (m, rep) = TriMesh::new(v.clone(), &f).unwrap();
            bodies.push((format!("liver {level}"), Body::new(FillSource::Mesh(m, rep), &BodyParams { max_level: level, ..Default::default() }).unwrap()));
        }
    }
    let only: Option<String> = std::env::var("ONLY").ok();
    let mat = Material { young: 1e5, poisson: 0.3, density: 1000.0, ..Default::default() };
    let threads: Vec<usize> = vec![1, rayon::current_num_threads()];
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
    println!("body | cells | caller | layout | slabs per phase | us | GFLOP/s (model 1200/cell)");
    for (name, body) in &bodies {
        if only.as_ref().is_some_and(|o| !name.contains(o.as_str())) {
            continue;
        }
        let x: Vec<f64> = (0..3 * body.node_count()).map(|i| ((i * 7919) % 1000) as f64 * 1e-3 - 0.5).collect();
        let mut y = vec![0.0; x.len()];
        if std::env::var("VARIANTS").is_err() {
            // The previous layout (8 colours of tiles sized for 16 threads), same run.
            let op = old_layout::MatrixFreeOperator::new(body, &mat);
            let row = |caller: &str, t: f64| {
                println!("{name} | {} | {caller} | old 8 colours, tile 2^{} | {:?} | {:.1} | {:.1}", op.cells(), op.tile_log2(), op.tiles_per_color(), t * 1e6, op.flops_per_apply() / t / 1e9);
            };
            let t = best_of(repeats, || op.apply_combined(1e-4, 1.0, &x, &mut y));
            row("main", t);
            let t = best_of(repeats, || rayon::scope(|_| op.apply_combined(1e-4, 1.0, &x, &mut y)));
            row("pool", t);
        }
        for (label, params) in &variants {
            let op = MatrixFreeOperator::with_params(body, &mat, params);
            let row = |caller: &str, t: f64| {
                println!("{name} | {} | {caller} | {label} | {:?} | {:.1} | {:.1}", op.cells(), op.slabs_per_phase(), t * 1e6, op.flops_per_apply() / t / 1e9);
            };
            // From the main thread (as Python calls it) and from inside the pool (as CG runs).
            let t = best_of(repeats, || op.apply_combined(1e-4, 1.0, &x, &mut y));
            row("main", t);
            let t = best_of(repeats, || rayon::scope(|_| op.apply_combined(1e-4, 1.0, &x, &mut y)));
            row("pool", t);
        }
    }
}
