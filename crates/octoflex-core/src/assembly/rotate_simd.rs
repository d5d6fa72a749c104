//! Per-cell node rotations of the corotational matrix-free operator, 8 nodes at once.
//!
//! A cell's 24 values are node-major (`v[3a + i]`, node `a`, component `i`). The rotated
//! kernel needs `v_a ← Rᵀ v_a` before the element product and `v_a ← R v_a` after it, for
//! the 8 nodes and one 3×3 `R` (row-major). Here the three components of the 8 nodes are
//! taken apart into three 8-wide vectors `X, Y, Z` (AVX-512: six two-source permutes, no
//! memory gathers; AVX2: two halves of 4), rotated with 9 products and 6 sums against
//! broadcast entries of `R`, and put back together:
//!
//! ```text
//! Rᵀ v:  X' = (r0 X + r3 Y) + r6 Z,   Y' = (r1 X + r4 Y) + r7 Z,   Z' = (r2 X + r5 Y) + r8 Z
//! R  v:  X' = (r0 X + r1 Y) + r2 Z,   Y' = (r3 X + r4 Y) + r5 Z,   Z' = (r6 X + r7 Y) + r8 Z
//! ```
//!
//! On the gather side the rotation is fused with the load ([`gather_rotate_cell`]): the
//! components of the 8 nodes are gathered straight into `X, Y, Z` (no scalar stores read
//! back by wide loads, which stall on store-to-load forwarding).
//!
//! Products and sums are separate instructions (no FMA) in exactly the order of the scalar
//! [`crate::fem::corotational::rot`] / [`rot_t`](crate::fem::corotational::rot_t), so every
//! path gives the same bits as the scalar one: results do not depend on the CPU, the
//! kernel or the thread count (each cell is rotated by itself).

/// Which implementation [`rotate_cell`] runs (`Auto`: the widest the CPU supports).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RotateKernel {
    Auto,
    Scalar,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    #[cfg(target_arch = "x86_64")]
    Avx512,
}

impl RotateKernel {
    /// The implementations this CPU can run (always `Scalar`).
    pub fn available() -> Vec<RotateKernel> {
        #[allow(unused_mut)]
        let mut v = vec![RotateKernel::Scalar];
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2") {
                v.push(RotateKernel::Avx2);
            }
            if std::arch::is_x86_feature_detected!("avx512f") {
                v.push(RotateKernel::Avx512);
            }
        }
        v
    }
}

/// `v_a ← Rᵀ v_a` (`transpose`) or `v_a ← R v_a` for the 8 nodes of a cell, with the widest
/// SIMD path of this CPU (bit-identical to the scalar one, see the module docs).
#[inline(always)]
pub fn rotate_cell(r: &[f64; 9], v: &mut [f64; 24], transpose: bool) {
    match FORCED.load(Ordering::Relaxed) {
        0 => {}
        1 => return rotate_scalar(r, v, transpose),
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `force_kernel` checked the feature.
        2 => return unsafe { x86::rotate_avx2(r, v, transpose) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        _ => return unsafe { x86::rotate_avx512(r, v, transpose) },
        #[cfg(not(target_arch = "x86_64"))]
        _ => {}
    }
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the feature was detected at run time.
            return unsafe { x86::rotate_avx512(r, v, transpose) };
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: as above.
            return unsafe { x86::rotate_avx2(r, v, transpose) };
        }
    }
    rotate_scalar(r, v, transpose)
}

use std::sync::atomic::{AtomicU8, Ordering};

/// The implementation [`rotate_cell`] runs process-wide (0: auto), see [`force_kernel`].
static FORCED: AtomicU8 = AtomicU8::new(0);

/// Makes [`rotate_cell`] (and so the rotated matrix-free operator) run `kernel` from now on
/// (`Auto` restores the default); for tests and timings: every path gives the same bits.
///
/// # Panics
/// If the CPU lacks the requested instructions.
pub fn force_kernel(kernel: RotateKernel) {
    assert!(kernel == RotateKernel::Auto || RotateKernel::available().contains(&kernel), "{kernel:?} not supported by this CPU");
    let code = match kernel {
        RotateKernel::Auto => 0,
        RotateKernel::Scalar => 1,
        #[cfg(target_arch = "x86_64")]
        RotateKernel::Avx2 => 2,
        #[cfg(target_arch = "x86_64")]
        RotateKernel::Avx512 => 3,
    };
    FORCED.store(code, Ordering::Relaxed);
}

/// `out_a = Rᵀ (w x[d_a..d_a+3])` for the 8 nodes of a cell: the gather of the rotated
/// kernel fused with its rotation. The SIMD paths load the three components of the 8
/// nodes straight into vectors (hardware gathers) and store the rotated values once; the
/// former scalar gather followed by wide loads of the same 24 values stalled on
/// store-to-load forwarding. Same bits as [`rotate_scalar`] after the scaled gather.
///
/// # Safety
/// Every `d_a + 2` must be a valid index of `x`.
#[inline(always)]
pub unsafe fn gather_rotate_cell(d: &[u32; 8], w: f64, r: &[f64; 9], x: *const f64, out: &mut [f64; 24]) {
    let forced = FORCED.load(Ordering::Relaxed);
    #[cfg(target_arch = "x86_64")]
    {
        if forced == 3 || (forced == 0 && std::arch::is_x86_feature_detected!("avx512f")) {
            return x86::gather_rotate_avx512(d, w, r, x, out);
        }
        if forced == 2 || (forced == 0 && std::arch::is_x86_feature_detected!("avx2")) {
            return x86::gather_rotate_avx2(d, w, r, x, out);
        }
    }
    let _ = forced;
    gather_rotate_scalar(d, w, r, x, out)
}

/// The portable [`gather_rotate_cell`]: scaled gather, then [`rotate_scalar`].
///
/// # Safety
/// As [`gather_rotate_cell`].
#[inline(always)]
pub unsafe fn gather_rotate_scalar(d: &[u32; 8], w: f64, r: &[f64; 9], x: *const f64, out: &mut [f64; 24]) {
    for a in 0..8 {
        let p = x.add(d[a] as usize);
        out[3 * a] = w * *p;
        out[3 * a + 1] = w * *p.add(1);
        out[3 * a + 2] = w * *p.add(2);
    }
    rotate_scalar(r, out, true);
}

/// [`rotate_cell`] with the implementation chosen (for tests and benchmarks).
///
/// # Panics
/// If the CPU lacks the requested instructions.
pub fn rotate_cell_with(kernel: RotateKernel, r: &[f64; 9], v: &mut [f64; 24], transpose: bool) {
    match kernel {
        RotateKernel::Auto => rotate_cell(r, v, transpose),
        RotateKernel::Scalar => rotate_scalar(r, v, transpose),
        #[cfg(target_arch = "x86_64")]
        RotateKernel::Avx2 => {
            assert!(std::arch::is_x86_feature_detected!("avx2"), "AVX2 not supported");
            // SAFETY: checked above.
            unsafe { x86::rotate_avx2(r, v, transpose) }
        }
        #[cfg(target_arch = "x86_64")]
        RotateKernel::Avx512 => {
            assert!(std::arch::is_x86_feature_detected!("avx512f"), "AVX-512 not supported");
            // SAFETY: checked above.
            unsafe { x86::rotate_avx512(r, v, transpose) }
        }
    }
}

/// The portable path: one node at a time with the scalar 3×3 products.
#[inline(always)]
pub fn rotate_scalar(r: &[f64; 9], v: &mut [f64; 24], transpose: bool) {
    use crate::fem::corotational::{rot, rot_t};
    for a in 0..8 {
        let x = [v[3 * a], v[3 * a + 1], v[3 * a + 2]];
        let y = if transpose { rot_t(r, x) } else { rot(r, x) };
        v[3 * a..3 * a + 3].copy_from_slice(&y);
    }
}

/// Row-major entries of `M` with `(X', Y', Z') = M (X, Y, Z)`: `Rᵀ` or `R`.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn coefficients(r: &[f64; 9], transpose: bool) -> [f64; 9] {
    if transpose {
        [r[0], r[3], r[6], r[1], r[4], r[7], r[2], r[5], r[8]]
    } else {
        *r
    }
}

/// The component-major forms of the AVX-512 paths, for a cell kernel that keeps a cell's
/// values as `[X (8 nodes), Y, Z]` between its gather and its scatter (no permutes to and
/// from node-major order): the same products and sums per node, so the same bits.
#[cfg(target_arch = "x86_64")]
pub(crate) mod soa {
    use super::x86::{gather_rotate_components, row512};
    use std::arch::x86_64::*;

    /// `out = [X', Y', Z']` with `(X', Y', Z')_a = Rᵀ (w x[d_a..d_a+3])`.
    ///
    /// # Safety
    /// As [`super::gather_rotate_cell`], and the CPU must support AVX-512F.
    #[inline(always)]
    pub(crate) unsafe fn gather_rotate(d: &[u32; 8], w: f64, r: &[f64; 9], x: *const f64, out: &mut [f64; 24]) {
        let [xn, yn, zn] = gather_rotate_components(d, w, r, x);
        let p = out.as_mut_ptr();
        _mm512_storeu_pd(p, xn);
        _mm512_storeu_pd(p.add(8), yn);
        _mm512_storeu_pd(p.add(16), zn);
    }

    /// `(X', Y', Z')_a = R (X, Y, Z)_a` for the 8 nodes.
    ///
    /// # Safety
    /// The CPU must support AVX-512F.
    #[inline(always)]
    pub(crate) unsafe fn rotate(r: &[f64; 9], x: __m512d, y: __m512d, z: __m512d) -> [__m512d; 3] {
        [row512(r[0], r[1], r[2], x, y, z), row512(r[3], r[4], r[5], x, y, z), row512(r[6], r[7], r[8], x, y, z)]
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::coefficients;
    use std::arch::x86_64::*;

    /// Two-source permute indices (0–7: first source, 8–15: second): node-major
    /// `A = v[0..8], B = v[8..16], C = v[16..24]` to components and back.
    const X_AB: [i64; 8] = [0, 3, 6, 9, 12, 15, 0, 0];
    const X_TC: [i64; 8] = [0, 1, 2, 3, 4, 5, 10, 13];
    const Y_AB: [i64; 8] = [1, 4, 7, 10, 13, 0, 0, 0];
    const Y_TC: [i64; 8] = [0, 1, 2, 3, 4, 8, 11, 14];
    const Z_AB: [i64; 8] = [2, 5, 8, 11, 14, 0, 0, 0];
    const Z_TC: [i64; 8] = [0, 1, 2, 3, 4, 9, 12, 15];
    // A = [X0 Y0 Z0 X1 Y1 Z1 X2 Y2], B = [Z2 X3 Y3 Z3 X4 Y4 Z4 X5], C = [Y5 Z5 X6 Y6 Z6 X7 Y7 Z7]
    const A_XY: [i64; 8] = [0, 8, 0, 1, 9, 0, 2, 10];
    const A_TZ: [i64; 8] = [0, 1, 8, 3, 4, 9, 6, 7];
    const B_XY: [i64; 8] = [0, 3, 11, 0, 4, 12, 0, 5];
    const B_TZ: [i64; 8] = [10, 1, 2, 11, 4, 5, 12, 7];
    const C_XY: [i64; 8] = [13, 0, 6, 14, 0, 7, 15, 0];
    const C_TZ: [i64; 8] = [0, 13, 2, 3, 14, 5, 6, 15];

    #[inline(always)]
    unsafe fn idx(i: &[i64; 8]) -> __m512i {
        _mm512_loadu_si512(i.as_ptr() as *const _)
    }

    /// `(m0 X + m1 Y) + m2 Z`, products and sums unfused (the scalar order).
    #[inline(always)]
    pub(super) unsafe fn row512(m0: f64, m1: f64, m2: f64, x: __m512d, y: __m512d, z: __m512d) -> __m512d {
        let s = _mm512_add_pd(_mm512_mul_pd(_mm512_set1_pd(m0), x), _mm512_mul_pd(_mm512_set1_pd(m1), y));
        _mm512_add_pd(s, _mm512_mul_pd(_mm512_set1_pd(m2), z))
    }

    /// The 8 nodes' `Rᵀ (w x[d_a..d_a+3])` as component vectors `X', Y', Z'`.
    #[inline(always)]
    pub(super) unsafe fn gather_rotate_components(d: &[u32; 8], w: f64, r: &[f64; 9], x: *const f64) -> [__m512d; 3] {
        let m = coefficients(r, true);
        let ix = _mm256_loadu_si256(d.as_ptr() as *const __m256i);
        let wv = _mm512_set1_pd(w);
        let xg = _mm512_mul_pd(wv, _mm512_i32gather_pd::<8>(ix, x as *const _));
        let yg = _mm512_mul_pd(wv, _mm512_i32gather_pd::<8>(ix, x.add(1) as *const _));
        let zg = _mm512_mul_pd(wv, _mm512_i32gather_pd::<8>(ix, x.add(2) as *const _));
        [row512(m[0], m[1], m[2], xg, yg, zg), row512(m[3], m[4], m[5], xg, yg, zg), row512(m[6], m[7], m[8], xg, yg, zg)]
    }

    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn gather_rotate_avx512(d: &[u32; 8], w: f64, r: &[f64; 9], x: *const f64, out: &mut [f64; 24]) {
        let [xn, yn, zn] = gather_rotate_components(d, w, r, x);
        let p = out.as_mut_ptr();
        _mm512_storeu_pd(p, _mm512_permutex2var_pd(_mm512_permutex2var_pd(xn, idx(&A_XY), yn), idx(&A_TZ), zn));
        _mm512_storeu_pd(p.add(8), _mm512_permutex2var_pd(_mm512_permutex2var_pd(xn, idx(&B_XY), yn), idx(&B_TZ), zn));
        _mm512_storeu_pd(p.add(16), _mm512_permutex2var_pd(_mm512_permutex2var_pd(xn, idx(&C_XY), yn), idx(&C_TZ), zn));
    }

    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn gather_rotate_avx2(d: &[u32; 8], w: f64, r: &[f64; 9], x: *const f64, out: &mut [f64; 24]) {
        let c = coefficients(r, true);
        let m: [__m256d; 9] = std::array::from_fn(|q| _mm256_set1_pd(c[q]));
        let wv = _mm256_set1_pd(w);
        for half in 0..2 {
            let ix = _mm_loadu_si128(d.as_ptr().add(4 * half) as *const __m128i);
            let xg = _mm256_mul_pd(wv, _mm256_i32gather_pd::<8>(x as *const _, ix));
            let yg = _mm256_mul_pd(wv, _mm256_i32gather_pd::<8>(x.add(1) as *const _, ix));
            let zg = _mm256_mul_pd(wv, _mm256_i32gather_pd::<8>(x.add(2) as *const _, ix));
            let xn = row256(m[0], m[1], m[2], xg, yg, zg);
            let yn = row256(m[3], m[4], m[5], xg, yg, zg);
            let zn = row256(m[6], m[7], m[8], xg, yg, zg);
            interleave4(xn, yn, zn, out.as_mut_ptr().add(12 * half));
        }
    }

    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn rotate_avx512(r: &[f64; 9], v: &mut [f64; 24], transpose: bool) {
        let m = coefficients(r, transpose);
        let p = v.as_mut_ptr();
        let a = _mm512_loadu_pd(p);
        let b = _mm512_loadu_pd(p.add(8));
        let c = _mm512_loadu_pd(p.add(16));
        let x = _mm512_permutex2var_pd(_mm512_permutex2var_pd(a, idx(&X_AB), b), idx(&X_TC), c);
        let y = _mm512_permutex2var_pd(_mm512_permutex2var_pd(a, idx(&Y_AB), b), idx(&Y_TC), c);
        let z = _mm512_permutex2var_pd(_mm512_permutex2var_pd(a, idx(&Z_AB), b), idx(&Z_TC), c);
        let xn = row512(m[0], m[1], m[2], x, y, z);
        let yn = row512(m[3], m[4], m[5], x, y, z);
        let zn = row512(m[6], m[7], m[8], x, y, z);
        _mm512_storeu_pd(p, _mm512_permutex2var_pd(_mm512_permutex2var_pd(xn, idx(&A_XY), yn), idx(&A_TZ), zn));
        _mm512_storeu_pd(p.add(8), _mm512_permutex2var_pd(_mm512_permutex2var_pd(xn, idx(&B_XY), yn), idx(&B_TZ), zn));
        _mm512_storeu_pd(p.add(16), _mm512_permutex2var_pd(_mm512_permutex2var_pd(xn, idx(&C_XY), yn), idx(&C_TZ), zn));
    }

    #[inline(always)]
    unsafe fn row256(m0: __m256d, m1: __m256d, m2: __m256d, x: __m256d, y: __m256d, z: __m256d) -> __m256d {
        _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(m0, x), _mm256_mul_pd(m1, y)), _mm256_mul_pd(m2, z))
    }

    /// 4 nodes (12 values) at `p`: components into three 4-wide vectors (a 3×4 transpose by
    /// lane permutes and blends), rotated, and back.
    #[inline(always)]
    unsafe fn rotate4(m: &[__m256d; 9], p: *mut f64) {
        // a = [x0 y0 z0 x1], b = [y1 z1 x2 y2], c = [z2 x3 y3 z3]
        let a = _mm256_loadu_pd(p);
        let b = _mm256_loadu_pd(p.add(4));
        let c = _mm256_loadu_pd(p.add(8));
        let ab_lo = _mm256_permute2f128_pd::<0x30>(a, b); // [x0 y0 | x2 y2]
        let ac_mid = _mm256_permute2f128_pd::<0x21>(a, c); // [z0 x1 | z2 x3]
        let bc_hi = _mm256_permute2f128_pd::<0x30>(b, c); // [y1 z1 | y3 z3]
        // x = [x0 x1 x2 x3]: x0,x2 from ab_lo (even), x1,x3 from ac_mid (odd)
        let x = _mm256_shuffle_pd::<0b1010>(ab_lo, ac_mid); // [ab_lo0, ac_mid1, ab_lo2, ac_mid3] = [x0 x1 x2 x3]
        // y = [y0 y1 y2 y3]: y0,y2 = ab_lo odd; y1,y3 = bc_hi even
        let y = _mm256_shuffle_pd::<0b0101>(ab_lo, bc_hi); // [ab_lo1, bc_hi0, ab_lo3, bc_hi2] = [y0 y1 y2 y3]
        // z = [z0 z1 z2 z3]: z0,z2 = ac_mid even; z1,z3 = bc_hi odd
        let z = _mm256_shuffle_pd::<0b1010>(ac_mid, bc_hi); // [ac_mid0, bc_hi1, ac_mid2, bc_hi3] = [z0 z1 z2 z3]
        let xn = row256(m[0], m[1], m[2], x, y, z);
        let yn = row256(m[3], m[4], m[5], x, y, z);
        let zn = row256(m[6], m[7], m[8], x, y, z);
        // Back: ab_lo' = [x0 y0 | x2 y2], ac_mid' = [z0 x1 | z2 x3], bc_hi' = [y1 z1 | y3 z3]
        interleave4(xn, yn, zn, p);
    }

    /// Components of 4 nodes back to node-major order at `p` (12 values).
    #[inline(always)]
    unsafe fn interleave4(xn: __m256d, yn: __m256d, zn: __m256d, p: *mut f64) {
        // `_mm256_shuffle_pd(a, b, k) = [a[k0], b[k1], a[2 + k2], b[2 + k3]]`:
        let ab_lo = _mm256_shuffle_pd::<0b0000>(xn, yn); // [x0 y0 | x2 y2]
        let ac_mid = _mm256_shuffle_pd::<0b1010>(zn, xn); // [z0 x1 | z2 x3]
        let bc_hi = _mm256_shuffle_pd::<0b1111>(yn, zn); // [y1 z1 | y3 z3]
        let a = _mm256_permute2f128_pd::<0x20>(ab_lo, ac_mid); // [x0 y0 | z0 x1]
        let b = _mm256_permute2f128_pd::<0x30>(bc_hi, ab_lo); // [y1 z1 | x2 y2]
        let c = _mm256_permute2f128_pd::<0x31>(ac_mid, bc_hi); // [z2 x3 | y3 z3]
        _mm256_storeu_pd(p, a);
        _mm256_storeu_pd(p.add(4), b);
        _mm256_storeu_pd(p.add(8), c);
    }

    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn rotate_avx2(r: &[f64; 9], v: &mut [f64; 24], transpose: bool) {
        let c = coefficients(r, transpose);
        let m = [
            _mm256_set1_pd(c[0]),
            _mm256_set1_pd(c[1]),
            _mm256_set1_pd(c[2]),
            _mm256_set1_pd(c[3]),
            _mm256_set1_pd(c[4]),
            _mm256_set1_pd(c[5]),
            _mm256_set1_pd(c[6]),
            _mm256_set1_pd(c[7]),
            _mm256_set1_pd(c[8]),
        ];
        rotate4(&m, v.as_mut_ptr());
        rotate4(&m, v.as_mut_ptr().add(12));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lcg(seed: &mut u64) -> f64 {
        *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((*seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }

    #[test]
    fn every_path_is_bit_identical_to_the_scalar_one() {
        let mut seed = 7u64;
        let kernels = RotateKernel::available();
        for _ in 0..500 {
            let r: [f64; 9] = std::array::from_fn(|_| lcg(&mut seed));
            let v: [f64; 24] = std::array::from_fn(|_| lcg(&mut seed) * 1e3);
            for transpose in [false, true] {
                let mut want = v;
                rotate_scalar(&r, &mut want, transpose);
                for &k in kernels.iter().chain([RotateKernel::Auto].iter()) {
                    let mut got = v;
                    rotate_cell_with(k, &r, &mut got, transpose);
                    for i in 0..24 {
                        assert_eq!(got[i].to_bits(), want[i].to_bits(), "{k:?} transpose {transpose} entry {i}");
                    }
                }
            }
        }
    }

    #[test]
    fn fused_gather_is_bit_identical_to_gather_then_rotate() {
        let mut seed = 11u64;
        let x: Vec<f64> = (0..3 * 100).map(|_| lcg(&mut seed)).collect();
        for _ in 0..200 {
            let d: [u32; 8] = std::array::from_fn(|_| 3 * ((lcg(&mut seed).abs() * 99.0) as u32));
            let r: [f64; 9] = std::array::from_fn(|_| lcg(&mut seed));
            let w = lcg(&mut seed);
            let mut want = [0.0; 24];
            for a in 0..8 {
                for i in 0..3 {
                    want[3 * a + i] = w * x[d[a] as usize + i];
                }
            }
            rotate_scalar(&r, &mut want, true);
            let mut kernels = RotateKernel::available();
            kernels.push(RotateKernel::Auto);
            for k in kernels {
                force_kernel(k);
                let mut got = [0.0; 24];
                // SAFETY: every offset + 2 < x.len().
                unsafe { gather_rotate_cell(&d, w, &r, x.as_ptr(), &mut got) };
                for i in 0..24 {
                    assert_eq!(got[i].to_bits(), want[i].to_bits(), "{k:?} entry {i}");
                }
            }
            force_kernel(RotateKernel::Auto);
        }
    }

    #[test]
    fn rotating_back_and_forth_is_the_identity_for_a_rotation() {
        // R = rotation about (1, 2, 3) by 1 rad (Rodrigues), Rᵀ R v = v to round-off.
        let (n, t) = ([1.0f64, 2.0, 3.0], 1.0f64);
        let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
        let k = [n[0] / l, n[1] / l, n[2] / l];
        let (s, c) = t.sin_cos();
        let r: [f64; 9] = std::array::from_fn(|q| {
            let (i, j) = (q / 3, q % 3);
            let kx = [[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]];
            (if i == j { c } else { 0.0 }) + s * kx[i][j] + (1.0 - c) * k[i] * k[j]
        });
        let v: [f64; 24] = std::array::from_fn(|i| i as f64 - 11.5);
        for kern in RotateKernel::available() {
            let mut w = v;
            rotate_cell_with(kern, &r, &mut w, true);
            assert!((0..24).any(|i| (w[i] - v[i]).abs() > 1e-3), "{kern:?} rotated nothing");
            rotate_cell_with(kern, &r, &mut w, false);
            for i in 0..24 {
                assert!((w[i] - v[i]).abs() < 1e-12, "{kern:?} entry {i}: {} vs {}", w[i], v[i]);
            }
        }
    }
}
