//! The cell kernels: gather a batch of cells (rotated to the cell frame where asked), `Y = E X`
//! (portable, AVX2 + FMA, AVX-512), scatter back (rotated back).

use super::{Mat24, MatrixFreeKernel};

/// `y`'s pointer, shared by the threads of one phase (they write disjoint entries).
#[derive(Clone, Copy)]
pub(super) struct SharedMut(pub(super) *mut f64);
unsafe impl Send for SharedMut {}
unsafe impl Sync for SharedMut {}

/// Cells ahead whose nodes are prefetched (x86-64 kernels): the nodes of one column-tile row are
/// contiguous, the rows are not, and the hardware prefetchers miss the row jumps once the
/// vectors outgrow L2.
const PREFETCH_CELLS: usize = 16;

/// # Safety
/// `y.0` must be valid for writes at every `dofs[c][a] + d` (`d < 3`), not written by any
/// other thread meanwhile, every offset + 2 must be < `x.len()`, and the kernel must be
/// supported by this CPU.
pub(super) unsafe fn run_tile(kernel: MatrixFreeKernel, e: &Mat24, dofs: &[[u32; 8]], w: &[f64], rot: Option<Rot<'_>>, x: &[f64], y: SharedMut) {
    match kernel {
        #[cfg(target_arch = "x86_64")]
        MatrixFreeKernel::Avx512 => x86::tile_avx512(e, dofs, w, rot, x, y),
        #[cfg(target_arch = "x86_64")]
        MatrixFreeKernel::Avx2 => x86::tile_avx2(e, dofs, w, rot, x, y),
        _ => tile_portable(e, dofs, w, rot, x, y),
    }
}

/// Per-cell rotations of a run of cells: `r[ids[k]]` belongs to the run's cell `k`.
/// `rest`: the cell side `h` where the rest-shape term of
/// [`MatrixFreeOperator::corotational_force`] is added.
#[derive(Clone, Copy)]
pub(super) struct Rot<'a> {
    pub(super) ids: &'a [u32],
    pub(super) r: &'a [[f64; 9]],
    pub(super) rest: Option<f64>,
    /// `E` with its rows in component-major order (row `8c + a` = node-major row
    /// `3a + c`), for the AVX-512 tile's component-major path.
    pub(super) e_soa: &'a Mat24,
}

/// Gathers a cell's values (scaled by `w`), rotated to the cell frame (`Rᵀ x`) if given,
/// plus `w (Rᵀ − I) X` for the rest corners `X` if asked.
#[inline(always)]
unsafe fn gather_cell(d: &[u32; 8], w: f64, rot: Option<Rot<'_>>, k: usize, x: *const f64, out: &mut [f64; 24]) {
    match rot {
        // Gather and rotation fused, 8 nodes at once (SIMD, bit-identical to the scalar path).
        Some(rot) => {
            let r = &rot.r[rot.ids[k] as usize];
            crate::assembly::rotate_simd::gather_rotate_cell(d, w, r, x, out);
            if let Some(h) = rot.rest {
                add_rest_term(r, w * h, out);
            }
        }
        None => gather(d, w, x, out),
    }
}

/// `out_a += s ((Rᵀ − I) o_a)` for the corner offsets `o_a ∈ {0, 1}³` (bit `d` of `a` along
/// axis `d`): `Rᵀ o_a` is the sum of the rows of `R` that `a`'s bits select. `out` is
/// node-major (entry `3a + c`), or component-major (`8c + a`) with `SOA`.
#[inline(always)]
fn add_rest_term(r: &[f64; 9], s: f64, out: &mut [f64; 24]) {
    add_rest_term_in::<false>(r, s, out)
}

#[inline(always)]
fn add_rest_term_in<const SOA: bool>(r: &[f64; 9], s: f64, out: &mut [f64; 24]) {
    for a in 1..8 {
        let mut t = [0.0; 3];
        for d in 0..3 {
            if (a >> d) & 1 == 1 {
                t[0] += r[3 * d];
                t[1] += r[3 * d + 1];
                t[2] += r[3 * d + 2];
                t[d] -= 1.0;
            }
        }
        for c in 0..3 {
            out[if SOA { 8 * c + a } else { 3 * a + c }] += s * t[c];
        }
    }
}

/// Rotates a cell's results back (`R y`) if given, then adds them into `y`.
#[inline(always)]
unsafe fn scatter_cell(d: &[u32; 8], yl: &mut [f64; 24], rot: Option<Rot<'_>>, k: usize, y: SharedMut) {
    if let Some(rot) = rot {
        crate::assembly::rotate_simd::rotate_cell(&rot.r[rot.ids[k] as usize], yl, false);
    }
    scatter(d, yl, y);
}

/// Gathers the 24 values of a cell, scaled by its weight.
#[inline(always)]
unsafe fn gather(d: &[u32; 8], w: f64, x: *const f64, out: &mut [f64; 24]) {
    for a in 0..8 {
        let p = x.add(d[a] as usize);
        out[3 * a] = w * *p;
        out[3 * a + 1] = w * *p.add(1);
        out[3 * a + 2] = w * *p.add(2);
    }
}

/// Adds the 24 values of a cell into `y`.
#[inline(always)]
unsafe fn scatter(d: &[u32; 8], yl: &[f64; 24], y: SharedMut) {
    for a in 0..8 {
        let p = y.0.add(d[a] as usize);
        *p += yl[3 * a];
        *p.add(1) += yl[3 * a + 1];
        *p.add(2) += yl[3 * a + 2];
    }
}

/// Portable kernel: batches of 4 cells, a loop nest the compiler vectorises for the
/// compile-time target (no FMA contraction: Rust does not fuse `a * b + c`).
unsafe fn tile_portable(e: &Mat24, dofs: &[[u32; 8]], w: &[f64], rot: Option<Rot<'_>>, x: &[f64], y: SharedMut) {
    const B: usize = 4;
    let xp = x.as_ptr();
    let mut xl = [[0.0f64; 24]; B];
    let mut c = 0;
    while c < dofs.len() {
        let m = (dofs.len() - c).min(B);
        for b in 0..B {
            // Pad a short last batch with weight 0 (its result is not scattered).
            let (cc, ww) = if b < m { (c + b, w[c + b]) } else { (c, 0.0) };
            gather_cell(&dofs[cc], ww, rot, cc, xp, &mut xl[b]);
        }
        let mut acc = [[0.0f64; 24]; B];
        for j in 0..24 {
            let col = &e[j];
            for b in 0..B {
                let xj = xl[b][j];
                for i in 0..24 {
                    acc[b][i] += col[i] * xj;
                }
            }
        }
        for b in 0..m {
            scatter_cell(&dofs[c + b], &mut acc[b], rot, c + b, y);
        }
        c += m;
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    //! Hand-vectorised kernels: `Y = E X` for a batch of cells as broadcast-FMA column
    //! updates, the accumulators of the whole batch in registers, each column of `E`
    //! loaded once per batch. AVX-512: 3 zmm per cell, 8 cells (24 accumulators of 32
    //! registers); AVX2: 6 ymm per cell, 2 cells (12 of 16). The rotated AVX-512 tile keeps
    //! a cell component-major from gather to scatter (`tile8::<true>`): it saves the 18
    //! permutes per cell of the node-major order, which share ports with the FMAs.
    use super::{gather, gather_cell, scatter_cell, Mat24, Rot, SharedMut, PREFETCH_CELLS};
    use std::arch::x86_64::*;

    #[inline(always)]
    unsafe fn prefetch_cells(dofs: &[[u32; 8]], from: usize, count: usize, x: *const f64, y: SharedMut) {
        let to = (from + count).min(dofs.len());
        for d in dofs.get(from..to).unwrap_or(&[]) {
            for &o in d {
                _mm_prefetch::<_MM_HINT_T0>(x.add(o as usize) as *const i8);
                _mm_prefetch::<_MM_HINT_T0>(y.0.add(o as usize) as *const i8);
            }
        }
    }

    /// `E X` for 8 cells: the columns of `E` in node-major order (`j = 3a + c`), each
    /// broadcast-FMA'd into the 3 accumulators of every cell. `SOA`: the cells' values
    /// `xl` and `E`'s rows are component-major (`8c + a`), so is the result.
    #[inline(always)]
    unsafe fn product8<const SOA: bool>(e: &Mat24, xl: &[[f64; 24]; 8]) -> [__m512d; 24] {
        let mut acc = [_mm512_setzero_pd(); 24];
        for j in 0..24 {
            let col = e[j].as_ptr();
            let c0 = _mm512_loadu_pd(col);
            let c1 = _mm512_loadu_pd(col.add(8));
            let c2 = _mm512_loadu_pd(col.add(16));
            let src = if SOA { 8 * (j % 3) + j / 3 } else { j };
            for b in 0..8 {
                let xb = _mm512_set1_pd(xl[b][src]);
                acc[3 * b] = _mm512_fmadd_pd(c0, xb, acc[3 * b]);
                acc[3 * b + 1] = _mm512_fmadd_pd(c1, xb, acc[3 * b + 1]);
                acc[3 * b + 2] = _mm512_fmadd_pd(c2, xb, acc[3 * b + 2]);
            }
        }
        acc
    }

    /// The AVX-512 tile: 8 cells per batch. Rotated (`ROTATED`, `rot` given), a cell stays
    /// component-major from gather to scatter: the gather's rotated values are `[X, Y, Z]`,
    /// the product runs over `E`'s columns in their node-major order (the FMA order of the
    /// node-major tile) with the rows component-major (`rot.e_soa`), so the accumulators are
    /// the 8 nodes' `X, Y, Z` and rotate back without permutes. The same bits as the AVX2
    /// tile (tested).
    #[inline(always)]
    unsafe fn tile8<const ROTATED: bool>(e: &Mat24, dofs: &[[u32; 8]], w: &[f64], rot: Option<Rot<'_>>, x: &[f64], y: SharedMut) {
        use crate::assembly::rotate_simd::soa;
        const B: usize = 8;
        let xp = x.as_ptr();
        let mut xl = [[0.0f64; 24]; B];
        let mut yl = [0.0f64; 24];
        let mut c = 0;
        while c < dofs.len() {
            let m = (dofs.len() - c).min(B);
            prefetch_cells(dofs, c + PREFETCH_CELLS, B, xp, y);
            for b in 0..B {
                let (cc, ww) = if b < m { (c + b, w[c + b]) } else { (c, 0.0) };
                match rot.filter(|_| ROTATED) {
                    Some(rot) => {
                        let r = &rot.r[rot.ids[cc] as usize];
                        soa::gather_rotate(&dofs[cc], ww, r, xp, &mut xl[b]);
                        if let Some(h) = rot.rest {
                            super::add_rest_term_in::<true>(r, ww * h, &mut xl[b]);
                        }
                    }
                    None => gather(&dofs[cc], ww, xp, &mut xl[b]),
                }
            }
            let acc = match rot.filter(|_| ROTATED) {
                Some(rot) => product8::<true>(rot.e_soa, &xl),
                None => product8::<false>(e, &xl),
            };
            for b in 0..m {
                let d = &dofs[c + b];
                let v = match rot.filter(|_| ROTATED) {
                    Some(rot) => soa::rotate(&rot.r[rot.ids[c + b] as usize], acc[3 * b], acc[3 * b + 1], acc[3 * b + 2]),
                    None => [acc[3 * b], acc[3 * b + 1], acc[3 * b + 2]],
                };
                let p = yl.as_mut_ptr();
                _mm512_storeu_pd(p, v[0]);
                _mm512_storeu_pd(p.add(8), v[1]);
                _mm512_storeu_pd(p.add(16), v[2]);
                // Entry (node a, component k) of the cell's result: at 8k + a rotated
                // (component-major), 3a + k otherwise.
                for a in 0..8 {
                    let q = y.0.add(d[a] as usize);
                    for k in 0..3 {
                        *q.add(k) += yl[if ROTATED { 8 * k + a } else { 3 * a + k }];
                    }
                }
            }
            c += m;
        }
    }

    #[target_feature(enable = "avx512f,fma")]
    pub(super) unsafe fn tile_avx512(e: &Mat24, dofs: &[[u32; 8]], w: &[f64], rot: Option<Rot<'_>>, x: &[f64], y: SharedMut) {
        match rot {
            Some(_) => tile8::<true>(e, dofs, w, rot, x, y),
            None => tile8::<false>(e, dofs, w, rot, x, y),
        }
    }

    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn tile_avx2(e: &Mat24, dofs: &[[u32; 8]], w: &[f64], rot: Option<Rot<'_>>, x: &[f64], y: SharedMut) {
        const B: usize = 2;
        let xp = x.as_ptr();
        let mut xl = [[0.0f64; 24]; B];
        let mut yl = [[0.0f64; 24]; B];
        let mut c = 0;
        while c < dofs.len() {
            let m = (dofs.len() - c).min(B);
            prefetch_cells(dofs, c + PREFETCH_CELLS, B, xp, y);
            for b in 0..B {
                let (cc, ww) = if b < m { (c + b, w[c + b]) } else { (c, 0.0) };
                gather_cell(&dofs[cc], ww, rot, cc, xp, &mut xl[b]);
            }
            let mut acc = [[_mm256_setzero_pd(); 6]; B];
            for j in 0..24 {
                let col = e[j].as_ptr();
                for b in 0..B {
                    let xb = _mm256_set1_pd(xl[b][j]);
                    for r in 0..6 {
                        acc[b][r] = _mm256_fmadd_pd(_mm256_loadu_pd(col.add(4 * r)), xb, acc[b][r]);
                    }
                }
            }
            for b in 0..B {
                for r in 0..6 {
                    _mm256_storeu_pd(yl[b].as_mut_ptr().add(4 * r), acc[b][r]);
                }
            }
            for b in 0..m {
                scatter_cell(&dofs[c + b], &mut yl[b], rot, c + b, y);
            }
            c += m;
        }
    }
}
