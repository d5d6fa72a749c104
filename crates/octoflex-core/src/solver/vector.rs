//! Vector kernels of the solvers, parallel and deterministic.
//!
//! Every loop works on fixed chunks of [`CHUNK`] entries (a multiple of 3, so 3-vectors
//! never straddle chunks). Reductions sum each chunk sequentially and then the chunk sums
//! in order, so the result is the same bit for bit with any number of threads — and the
//! same whether a loop ran in parallel or not (short vectors run sequentially, where the
//! fork/join would cost more than the loop).

use rayon::prelude::*;

/// Entries per chunk (3 × 2048).
pub const CHUNK: usize = 6144;
/// Below this many entries loops run on the calling thread.
const PARALLEL_FROM: usize = 4 * CHUNK;

/// `Σ a_i b_i`, chunked (see the module docs).
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    debug_assert_eq!(a.len(), b.len());
    let part = |(x, y): (&[f64], &[f64])| x.iter().zip(y).map(|(p, q)| p * q).sum::<f64>();
    if a.len() < PARALLEL_FROM {
        a.chunks(CHUNK).zip(b.chunks(CHUNK)).map(part).fold(0.0, |s, p| s + p)
    } else {
        let parts: Vec<f64> = a.par_chunks(CHUNK).zip(b.par_chunks(CHUNK)).map(part).collect();
        parts.iter().fold(0.0, |s, p| s + p)
    }
}

/// Several dot products `Σ a_i b_i` in one pass over the vectors, each bit for bit what
/// [`dot`] gives for its pair.
pub fn dots(pairs: &[(&[f64], &[f64])]) -> Vec<f64> {
    let n = pairs.first().map_or(0, |p| p.0.len());
    debug_assert!(pairs.iter().all(|(a, b)| a.len() == n && b.len() == n));
    let part = |c: usize| -> Vec<f64> {
        let r = c * CHUNK..((c + 1) * CHUNK).min(n);
        pairs.iter().map(|(a, b)| a[r.clone()].iter().zip(&b[r.clone()]).map(|(p, q)| p * q).sum::<f64>()).collect()
    };
    let chunks = n.div_ceil(CHUNK);
    let parts: Vec<Vec<f64>> = if n < PARALLEL_FROM { (0..chunks).map(part).collect() } else { (0..chunks).into_par_iter().map(part).collect() };
    (0..pairs.len()).map(|k| parts.iter().fold(0.0, |s, p| s + p[k])).collect()
}

/// Runs `f(offset, chunk_of_y)` over the chunks of `y` (in parallel when long).
pub fn for_chunks(y: &mut [f64], f: impl Fn(usize, &mut [f64]) + Sync + Send) {
    if y.len() < PARALLEL_FROM {
        y.chunks_mut(CHUNK).enumerate().for_each(|(k, c)| f(k * CHUNK, c));
    } else {
        y.par_chunks_mut(CHUNK).enumerate().for_each(|(k, c)| f(k * CHUNK, c));
    }
}

/// Runs `f(offset, chunk_of_x, chunk_of_y)` over matching chunks of two vectors.
pub fn for_chunks2(x: &mut [f64], y: &mut [f64], f: impl Fn(usize, &mut [f64], &mut [f64]) + Sync + Send) {
    debug_assert_eq!(x.len(), y.len());
    if x.len() < PARALLEL_FROM {
        x.chunks_mut(CHUNK).zip(y.chunks_mut(CHUNK)).enumerate().for_each(|(k, (a, b))| f(k * CHUNK, a, b));
    } else {
        x.par_chunks_mut(CHUNK).zip(y.par_chunks_mut(CHUNK)).enumerate().for_each(|(k, (a, b))| f(k * CHUNK, a, b));
    }
}

/// Indices of the `true` entries of a mask.
pub fn true_indices(mask: &[bool]) -> Vec<u32> {
    mask.iter().enumerate().filter(|(_, &m)| m).map(|(i, _)| i as u32).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fused_dots_give_the_bits_of_dot() {
        for n in [10, 100_003] {
            let a: Vec<f64> = (0..n).map(|i| ((i * 7919) % 1013) as f64 * 1e-3 - 0.5).collect();
            let b: Vec<f64> = (0..n).map(|i| ((i * 104729) % 997) as f64 * 1e-2 + 0.1).collect();
            let d = dots(&[(&a, &b), (&b, &b), (&a, &a)]);
            assert_eq!(d.iter().map(|x| x.to_bits()).collect::<Vec<_>>(), [dot(&a, &b), dot(&b, &b), dot(&a, &a)].map(|x| x.to_bits()));
        }
        assert!(dots(&[]).is_empty());
    }

    #[test]
    fn dot_is_the_same_sequential_and_parallel() {
        let a: Vec<f64> = (0..100_003).map(|i| ((i * 7919) % 1013) as f64 * 1e-3 - 0.5).collect();
        let b: Vec<f64> = (0..100_003).map(|i| ((i * 104729) % 997) as f64 * 1e-2 + 0.1).collect();
        let chunked = a.chunks(CHUNK).zip(b.chunks(CHUNK)).map(|(x, y)| x.iter().zip(y).map(|(p, q)| p * q).sum::<f64>()).fold(0.0, |s, p| s + p);
        assert_eq!(dot(&a, &b).to_bits(), chunked.to_bits());
        let exact: f64 = a.iter().zip(&b).map(|(p, q)| p * q).sum();
        assert!((dot(&a, &b) - exact).abs() <= 1e-9 * exact.abs());
    }
}
