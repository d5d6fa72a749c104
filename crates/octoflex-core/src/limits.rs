//! Machine limits measured in-process, to judge kernels against: the memory bandwidth of
//! a STREAM-style triad and the FLOP rate of a large dense matrix product, both on the
//! global rayon pool (all threads the kernels use); and the timings of the fine-level
//! operator kernels of a body with the sizes they read ([`operator_kernels`]; the byte
//! and flop model that turns those into rates is the Python bench's).

use crate::assembly::{MatrixFreeOperator, Operators};
use crate::fem::Material;
use crate::body::Body;
use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, Par};
use rayon::prelude::*;
use std::time::Instant;

/// Parallel chunk of the triad (doubles).
const CHUNK: usize = 1 << 15;

/// Memory bandwidth (bytes/s) of the triad `a[i] = b[i] + s c[i]` on three arrays of
/// `len` doubles, best of `repeats` (≥ 1) passes after one warm-up pass.
///
/// Bytes counted per element: 24 (read `b` and `c`, write `a`), the STREAM convention;
/// write-allocate traffic (reading `a` into the cache before writing it) is not counted.
/// Use arrays much larger than the last-level cache, e.g. `len = 4 << 20` (3 × 32 MiB).
pub fn stream_triad(len: usize, repeats: usize) -> f64 {
    let len = len.max(CHUNK);
    // First touch in parallel, so pages land where the threads run.
    let mut a = vec_par(len, 0.0);
    let b = vec_par(len, 1.0);
    let c = vec_par(len, 2.0);
    let s = 0.5;
    let mut best = f64::INFINITY;
    for r in 0..repeats.max(1) + 1 {
        let t0 = Instant::now();
        a.par_chunks_mut(CHUNK).zip(b.par_chunks(CHUNK)).zip(c.par_chunks(CHUNK)).for_each(|((a, b), c)| {
            for ((a, b), c) in a.iter_mut().zip(b).zip(c) {
                *a = b + s * c;
            }
        });
        let dt = t0.elapsed().as_secs_f64();
        if r > 0 {
            best = best.min(dt);
        }
    }
    std::hint::black_box(&a);
    assert!(a[len / 2] == 2.0, "triad result");
    24.0 * len as f64 / best
}

fn vec_par(len: usize, v: f64) -> Vec<f64> {
    let mut x: Vec<f64> = Vec::with_capacity(len);
    // SAFETY: f64 has no invalid bit patterns; every element is written right below.
    #[allow(clippy::uninit_vec)]
    unsafe {
        x.set_len(len)
    };
    x.par_chunks_mut(CHUNK).for_each(|c| c.fill(v));
    x
}

/// FLOP rate (flop/s) of `C = A B` for `n × n` dense f64 matrices by faer's matmul on
/// the rayon pool, best of `repeats` (≥ 1) after one warm-up; `2 n³` flops per product.
pub fn dense_matmul_flops(n: usize, repeats: usize) -> f64 {
    let n = n.max(16);
    let a = Mat::<f64>::from_fn(n, n, |i, j| ((i * 7 + j * 13) % 17) as f64 / 17.0 - 0.5);
    let b = Mat::<f64>::from_fn(n, n, |i, j| ((i * 11 + j * 5) % 19) as f64 / 19.0 - 0.5);
    let mut c = Mat::<f64>::zeros(n, n);
    let mut best = f64::INFINITY;
    for r in 0..repeats.max(1) + 1 {
        let t0 = Instant::now();
        matmul(c.as_mut(), Accum::Replace, a.as_ref(), b.as_ref(), 1.0, Par::rayon(0));
        let dt = t0.elapsed().as_secs_f64();
        if r > 0 {
            best = best.min(dt);
        }
    }
    std::hint::black_box(&c);
    2.0 * (n as f64).powi(3) / best
}

/// Threads of the global rayon pool.
pub fn threads() -> usize {
    rayon::current_num_threads()
}

/// Coefficients `(a, b)` of the combined kernels `a K + b M` (an implicit Euler system at
/// `dt = 0.01 s` scaled by the mass: `dt² K + M`).
pub const COMBINED: (f64, f64) = (1e-4, 1.0);

/// One timed kernel of [`operator_kernels`]: best and median seconds per application.
#[derive(Debug, Clone, Copy)]
pub struct KernelTiming {
    pub name: &'static str,
    pub best: f64,
    pub median: f64,
}

/// What [`operator_kernels`] measured on a body: the timings, and the sizes a model of
/// the bytes and flops of each kernel needs.
#[derive(Debug, Clone)]
pub struct KernelReport {
    pub cells: usize,
    pub nodes: usize,
    /// Non-zero 3×3 blocks of the assembled `K` (and `M`, same pattern).
    pub nnz_blocks: usize,
    /// Entries of the block-CSR row pointer (`nodes + 1`).
    pub row_ptr_len: usize,
    pub matrix_free_kernel: &'static str,
    pub matrix_free_tile_log2: u32,
    pub matrix_free_slabs: [usize; 2],
    /// Bytes of the matrix-free operator ([`MatrixFreeOperator::bytes`]).
    pub matrix_free_bytes: usize,
    /// Flops of one matrix-free application ([`MatrixFreeOperator::flops_per_apply`]).
    pub matrix_free_flops: f64,
    pub assemble_seconds: f64,
    pub matrix_free_setup_seconds: f64,
    /// `bsr_k`, `bsr_k_plus_m`, `matrix_free_k`, `matrix_free_k_plus_m`.
    pub timings: Vec<KernelTiming>,
    /// Bytes of every data structure of the body and its operators, by name.
    pub structures: Vec<(String, usize)>,
    /// Relative 2-norm difference matrix-free vs block-sparse, for `K` and `a K + b M`.
    pub difference_k: f64,
    pub difference_combined: f64,
}

fn time_kernel(repeats: usize, mut f: impl FnMut()) -> (f64, f64) {
    f(); // warm-up (caches, page faults of the output)
    let mut t: Vec<f64> = (0..repeats.max(1))
        .map(|_| {
            let t0 = Instant::now();
            f();
            t0.elapsed().as_secs_f64()
        })
        .collect();
    t.sort_by(|a, b| a.total_cmp(b));
    (t[0], t[t.len() / 2])
}

fn relative_difference(a: &[f64], b: &[f64]) -> f64 {
    let d: f64 = a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>().sqrt();
    let n: f64 = b.iter().map(|y| y * y).sum::<f64>().sqrt();
    d / n.max(f64::MIN_POSITIVE)
}

/// Times the fine-level operator applications `y = A x` of a body on `3 n` DOFs, each
/// `repeats` (≥ 1) times after a warm-up: the assembled block-CSR `K` (`bsr_k`) and
/// `a K + b M` from the two value arrays of one pattern (`bsr_k_plus_m`), the matrix-free
/// `K` and `a K + b M` (per-cell `fill h E` with one shared 24×24 `E`), `(a, b)` =
/// [`COMBINED`]; checks that both paths agree, and lists the bytes of every structure.
pub fn operator_kernels(body: &Body, material: &Material, repeats: usize) -> KernelReport {
    let t0 = Instant::now();
    let ops = Operators::assemble(body, material);
    let assemble_seconds = t0.elapsed().as_secs_f64();
    let t0 = Instant::now();
    let mf = MatrixFreeOperator::new(body, material);
    let matrix_free_setup_seconds = t0.elapsed().as_secs_f64();

    let n = body.node_count();
    let k = &ops.stiffness;
    // A fixed xorshift input in [-1, 1): the same numbers on every run.
    let mut s = 0x2545_f491_4f6c_dd1du64;
    let x: Vec<f64> = (0..3 * n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 11) as f64 / (1u64 << 52) as f64 - 1.0
        })
        .collect();
    let mut y = vec![0.0; 3 * n];
    let mut z = vec![0.0; 3 * n];
    let (a, b) = COMBINED;

    k.apply(&x, &mut y);
    mf.apply(&x, &mut z);
    let difference_k = relative_difference(&z, &y);
    k.apply_combined(&[(a, &k.vals), (b, &ops.mass)], &x, &mut y);
    mf.apply_combined(a, b, &x, &mut z);
    let difference_combined = relative_difference(&z, &y);

    let mut timings = Vec::new();
    let mut timed = |name, (best, median)| timings.push(KernelTiming { name, best, median });
    timed("bsr_k", time_kernel(repeats, || k.apply(&x, &mut y)));
    timed("bsr_k_plus_m", time_kernel(repeats, || k.apply_combined(&[(a, &k.vals), (b, &ops.mass)], &x, &mut y)));
    timed("matrix_free_k", time_kernel(repeats, || mf.apply(&x, &mut z)));
    timed("matrix_free_k_plus_m", time_kernel(repeats, || mf.apply_combined(a, b, &x, &mut z)));
    std::hint::black_box((&y, &z));

    let mut structures: Vec<(String, usize)> = Vec::new();
    for (l, lc) in body.octree.levels.iter().enumerate() {
        structures.push((format!("octree_level_{l}"), lc.keys.len() * 8 + lc.fill.len() * 8));
    }
    let h = &body.hierarchy;
    let sum = |f: &dyn Fn(&crate::hierarchy::LevelVertices) -> usize| h.levels.iter().map(f).sum::<usize>();
    structures.push(("hierarchy_vertex_keys".into(), sum(&|l| l.keys.len() * 8)));
    structures.push(("hierarchy_parents".into(), sum(&|l| l.parent_ptr.len() * 4 + l.parent_idx.len() * 4 + l.parent_w.len() * 8)));
    structures.push(("hierarchy_cell_corners".into(), sum(&|l| l.cell_corners.len() * 32)));
    structures.push(("hierarchy_coefficient_maps".into(), sum(&|l| l.coef_of.len() * 4 + l.new_vertices.len() * 4)));
    structures.push(("bsr_pattern".into(), k.row_ptr.len() * 4 + k.cols.len() * 4));
    structures.push(("bsr_k_values".into(), k.vals.len() * 72));
    structures.push(("bsr_m_values".into(), ops.mass.len() * 72));
    structures.push(("cell_scatter_map".into(), ops.cell_blocks.len() * 256));
    structures.push(("dof_vector".into(), 3 * n * 8));
    structures.push(("matrix_free".into(), mf.bytes()));

    KernelReport {
        cells: body.octree.fine_cells(),
        nodes: n,
        nnz_blocks: k.cols.len(),
        row_ptr_len: k.row_ptr.len(),
        matrix_free_kernel: mf.kernel().name(),
        matrix_free_tile_log2: mf.tile_log2(),
        matrix_free_slabs: mf.slabs_per_phase(),
        matrix_free_bytes: mf.bytes(),
        matrix_free_flops: mf.flops_per_apply(),
        assemble_seconds,
        matrix_free_setup_seconds,
        timings,
        structures,
        difference_k,
        difference_combined,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limits_are_positive_and_finite() {
        let bw = stream_triad(1 << 18, 2);
        assert!(bw.is_finite() && bw > 1e8, "{bw}");
        let f = dense_matmul_flops(128, 2);
        assert!(f.is_finite() && f > 1e7, "{f}");
        assert!(threads() >= 1);
    }

    #[test]
    fn operator_kernels_agree_and_are_timed() {
        let params = crate::body::BodyParams { max_level: 2, ..Default::default() };
        let body = Body::new(crate::body::FillSource::Box { lo: [0.0; 3], hi: [1.0, 0.5, 0.5] }, &params).unwrap();
        let r = operator_kernels(&body, &Material::default(), 2);
        assert_eq!(r.timings.len(), 4);
        assert!(r.timings.iter().all(|t| t.best > 0.0 && t.best <= t.median), "{:?}", r.timings);
        assert!(r.difference_k < 1e-12 && r.difference_combined < 1e-12, "{} {}", r.difference_k, r.difference_combined);
        assert_eq!(r.row_ptr_len, r.nodes + 1);
        assert!(r.structures.iter().any(|(n, b)| n == "matrix_free" && *b == r.matrix_free_bytes));
    }
}
