//! Machine limits measured in-process, to judge kernels against: the memory bandwidth of
//! a STREAM-style triad and the FLOP rate of a large dense matrix product, both on the
//! global rayon pool (all threads the kernels use).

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
}
