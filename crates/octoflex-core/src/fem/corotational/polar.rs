//! The polar decomposition `F = R S` of cell deformation gradients: the SVD path, the
//! scaled Newton path (scalar, and in lanes with an AVX-512 instantiation) and the batched
//! per-cell rotations.

use super::{centre_gradient_rows, to_rows};
use nalgebra::Matrix3;

/// Rotational factor of the polar decomposition `F = R S`, robust to inversion
/// (see the module docs). Returns the identity for non-finite input.
pub fn polar_rotation(f: &Matrix3<f64>) -> Matrix3<f64> {
    if !f.iter().all(|v| v.is_finite()) {
        return Matrix3::identity();
    }
    if let Some(r) = polar_rotation_newton(&to_rows(f)) {
        return Matrix3::from_row_slice(&r);
    }
    polar_rotation_svd(f)
}

/// Cofactor matrix `cof(X) = det(X) X⁻ᵀ` of a row-major 3×3 and `det X`.
#[inline(always)]
pub(super) fn cofactor(x: &[f64; 9]) -> ([f64; 9], f64) {
    let c = [
        x[4] * x[8] - x[5] * x[7],
        x[5] * x[6] - x[3] * x[8],
        x[3] * x[7] - x[4] * x[6],
        x[2] * x[7] - x[1] * x[8],
        x[0] * x[8] - x[2] * x[6],
        x[1] * x[6] - x[0] * x[7],
        x[1] * x[5] - x[2] * x[4],
        x[2] * x[3] - x[0] * x[5],
        x[0] * x[4] - x[1] * x[3],
    ];
    let det = x[0] * c[0] + x[1] * c[1] + x[2] * c[2];
    (c, det)
}

#[inline(always)]
fn norm2(x: &[f64; 9]) -> f64 {
    x.iter().map(|v| v * v).sum()
}

/// Squared Frobenius norm of a Newton step below which [`polar_rotation_newton`] stops
/// scaling: the scaling (three square roots and two divisions per step) speeds up the
/// first steps, far from the rotation; from a step of 0.1 on the unscaled iteration
/// converges quadratically by itself. The Newton part of the realtime liver's rotations
/// (Nmax 5, AVX-512, one thread) went from 71 to 53 ns per cell.
const NEWTON_UNSCALED_BELOW: f64 = 1e-2;

/// The fast path of [`polar_rotation`] on a row-major `F`: the Newton iteration
/// `X ← ½(γX + X⁻ᵀ/γ)` with the Frobenius scaling `γ = (‖X⁻¹‖/‖X‖)^½` (Higham) while the
/// steps are large (see [`NEWTON_UNSCALED_BELOW`]), `γ = 1` after, the inverse from the
/// cofactors (no general inverse, no cube root), finished by one more step once it has
/// converged to 1e-8 (quadratic convergence: the result is orthogonal to round-off). `None` for cells near or past inversion (`det F` small against `‖F‖³`)
/// or when the result is not a proper rotation to 1e-12: the SVD then decides.
#[inline]
pub fn polar_rotation_newton(f: &[f64; 9]) -> Option<[f64; 9]> {
    let n2 = norm2(f);
    let (_, det) = cofactor(f);
    // det > 1e-2 ‖F‖³ / 3^{3/2}: far enough from inversion for Newton.
    if !(det > 1e-2 * n2 * n2.sqrt() / (3.0 * 3.0f64.sqrt())) {
        return None;
    }
    let mut x = *f;
    let (mut finished, mut unscaled) = (false, false);
    for _ in 0..40 {
        let (c, d) = cofactor(&x);
        if !(d > 0.0) {
            return None;
        }
        // ‖X⁻ᵀ‖ = ‖cof X‖ / |det X|
        let g = if unscaled { 1.0 } else { ((norm2(&c).sqrt() / d) / norm2(&x).sqrt()).sqrt() };
        let (a, b) = (0.5 * g, 0.5 / (g * d));
        let mut diff = 0.0;
        for q in 0..9 {
            let next = a * x[q] + b * c[q];
            diff += (next - x[q]) * (next - x[q]);
            x[q] = next;
        }
        if finished {
            break;
        }
        finished = diff < 1e-16 * 3.0;
        unscaled |= diff < NEWTON_UNSCALED_BELOW;
    }
    if !finished {
        return None;
    }
    orthogonal_to_round_off(&x).then_some(x)
}

/// `‖XᵀX − I‖² < 1e-24` (row-major `X`).
#[inline]
fn orthogonal_to_round_off(x: &[f64; 9]) -> bool {
    let mut o = 0.0;
    for i in 0..3 {
        for j in 0..3 {
            let s = x[i] * x[j] + x[3 + i] * x[3 + j] + x[6 + i] * x[6 + j] - if i == j { 1.0 } else { 0.0 };
            o += s * s;
        }
    }
    o < 1e-24
}

/// [`polar_rotation_newton`] on `L` matrices at once: lane by lane the same operations in
/// the same order, so the same bits, but the lanes' iterations are independent and
/// overlap (one matrix alone waits on its square roots and divisions), and the lane loops
/// vectorise. A lane stops where the scalar iteration would. Eight lanes on a CPU with
/// AVX-512 run [`x86::newton_lanes8`], the same operations on 8-wide vectors.
pub fn polar_rotation_newton_lanes<const L: usize>(f: &[[f64; 9]; L]) -> [Option<[f64; 9]>; L] {
    #[cfg(target_arch = "x86_64")]
    if L == 8 && std::arch::is_x86_feature_detected!("avx512f") {
        let f8: &[[f64; 9]; 8] = f.as_slice().try_into().expect("8 lanes");
        // SAFETY: the feature was detected at run time.
        let r = unsafe { x86::newton_lanes8(f8) };
        return std::array::from_fn(|l| r[l]);
    }
    // Structure of arrays: x[q][l] is entry q of lane l.
    let mut x = [[0.0f64; L]; 9];
    for q in 0..9 {
        for l in 0..L {
            x[q][l] = f[l][q];
        }
    }
    let mut active = [true; L];
    let mut finished = [false; L];
    {
        let (_, det) = cofactor_lanes(&x);
        let n2 = norm2_lanes(&x);
        for l in 0..L {
            if !(det[l] > 1e-2 * n2[l] * n2[l].sqrt() / (3.0 * 3.0f64.sqrt())) {
                active[l] = false;
            }
        }
    }
    let mut failed = active.map(|a| !a);
    let mut unscaled = [false; L];
    for _ in 0..40 {
        if !active.iter().any(|&a| a) {
            break;
        }
        let (c, d) = cofactor_lanes(&x);
        let (nx2, nc2) = (norm2_lanes(&x), norm2_lanes(&c));
        let mut a = [0.0; L];
        let mut b = [0.0; L];
        for l in 0..L {
            let g = if unscaled[l] { 1.0 } else { ((nc2[l].sqrt() / d[l]) / nx2[l].sqrt()).sqrt() };
            a[l] = 0.5 * g;
            b[l] = 0.5 / (g * d[l]);
        }
        let mut next = [[0.0; L]; 9];
        let mut diff = [0.0; L];
        for q in 0..9 {
            for l in 0..L {
                next[q][l] = a[l] * x[q][l] + b[l] * c[q][l];
                diff[l] += (next[q][l] - x[q][l]) * (next[q][l] - x[q][l]);
            }
        }
        for l in 0..L {
            if !active[l] {
                continue;
            }
            if !(d[l] > 0.0) {
                active[l] = false;
                failed[l] = true;
                continue;
            }
            for q in 0..9 {
                x[q][l] = next[q][l];
            }
            if finished[l] {
                active[l] = false;
            } else {
                finished[l] = diff[l] < 1e-16 * 3.0;
                unscaled[l] |= diff[l] < NEWTON_UNSCALED_BELOW;
            }
        }
    }
    std::array::from_fn(|l| {
        if failed[l] || !finished[l] {
            return None;
        }
        let r: [f64; 9] = std::array::from_fn(|q| x[q][l]);
        orthogonal_to_round_off(&r).then_some(r)
    })
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    //! [`super::polar_rotation_newton_lanes`] for 8 lanes in AVX-512 registers: entry `q`
    //! of the 8 matrices in one vector, every product, sum, square root and division the
    //! scalar iteration's, in its order (no FMA), so the same bits; the lane bookkeeping in
    //! mask registers.
    use super::orthogonal_to_round_off;
    use std::arch::x86_64::*;

    #[inline(always)]
    unsafe fn cofactor(x: &[__m512d; 9]) -> ([__m512d; 9], __m512d) {
        let m = |a: usize, b: usize, c: usize, d: usize| _mm512_sub_pd(_mm512_mul_pd(x[a], x[b]), _mm512_mul_pd(x[c], x[d]));
        let c = [m(4, 8, 5, 7), m(5, 6, 3, 8), m(3, 7, 4, 6), m(2, 7, 1, 8), m(0, 8, 2, 6), m(1, 6, 0, 7), m(1, 5, 2, 4), m(2, 3, 0, 5), m(0, 4, 1, 3)];
        let det = _mm512_add_pd(_mm512_add_pd(_mm512_mul_pd(x[0], c[0]), _mm512_mul_pd(x[1], c[1])), _mm512_mul_pd(x[2], c[2]));
        (c, det)
    }

    #[inline(always)]
    unsafe fn norm2(x: &[__m512d; 9]) -> __m512d {
        let mut n = _mm512_mul_pd(x[0], x[0]);
        for v in &x[1..] {
            n = _mm512_add_pd(n, _mm512_mul_pd(*v, *v));
        }
        n
    }

    /// # Safety
    /// The CPU must support AVX-512F.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn newton_lanes8(f: &[[f64; 9]; 8]) -> [Option<[f64; 9]>; 8] {
        let mut x: [__m512d; 9] = std::array::from_fn(|q| _mm512_setr_pd(f[0][q], f[1][q], f[2][q], f[3][q], f[4][q], f[5][q], f[6][q], f[7][q]));
        let (_, det) = cofactor(&x);
        let n2 = norm2(&x);
        // det > 1e-2 ‖F‖³ / 3^{3/2} (as the scalar path: NaN compares false).
        let bound = _mm512_div_pd(_mm512_mul_pd(_mm512_mul_pd(_mm512_set1_pd(1e-2), n2), _mm512_sqrt_pd(n2)), _mm512_set1_pd(3.0 * 3.0f64.sqrt()));
        let mut active: __mmask8 = _mm512_cmp_pd_mask::<_CMP_GT_OQ>(det, bound);
        let mut failed: __mmask8 = !active;
        let (mut finished, mut unscaled): (__mmask8, __mmask8) = (0, 0);
        let (half, one, tol, unscaled_below) = (_mm512_set1_pd(0.5), _mm512_set1_pd(1.0), _mm512_set1_pd(1e-16 * 3.0), _mm512_set1_pd(super::NEWTON_UNSCALED_BELOW));
        for _ in 0..40 {
            if active == 0 {
                break;
            }
            let (c, d) = cofactor(&x);
            let g = if active & !unscaled == 0 {
                one
            } else {
                let (nx2, nc2) = (norm2(&x), norm2(&c));
                let scaled = _mm512_sqrt_pd(_mm512_div_pd(_mm512_div_pd(_mm512_sqrt_pd(nc2), d), _mm512_sqrt_pd(nx2)));
                _mm512_mask_blend_pd(unscaled, scaled, one)
            };
            let a = _mm512_mul_pd(half, g);
            let b = _mm512_div_pd(half, _mm512_mul_pd(g, d));
            let positive = _mm512_cmp_pd_mask::<_CMP_GT_OQ>(d, _mm512_setzero_pd());
            let update = active & positive;
            failed |= active & !positive;
            let mut diff = _mm512_setzero_pd();
            for q in 0..9 {
                let next = _mm512_add_pd(_mm512_mul_pd(a, x[q]), _mm512_mul_pd(b, c[q]));
                let t = _mm512_sub_pd(next, x[q]);
                diff = _mm512_add_pd(diff, _mm512_mul_pd(t, t));
                x[q] = _mm512_mask_blend_pd(update, x[q], next);
            }
            let continuing = update & !finished;
            // A finished lane has just taken its last step: it stops.
            finished |= continuing & _mm512_cmp_pd_mask::<_CMP_LT_OQ>(diff, tol);
            unscaled |= continuing & _mm512_cmp_pd_mask::<_CMP_LT_OQ>(diff, unscaled_below);
            active = continuing;
        }
        let mut lanes = [[0.0; 8]; 9];
        for q in 0..9 {
            _mm512_storeu_pd(lanes[q].as_mut_ptr(), x[q]);
        }
        std::array::from_fn(|l| {
            if (failed >> l) & 1 == 1 || (finished >> l) & 1 == 0 {
                return None;
            }
            let r: [f64; 9] = std::array::from_fn(|q| lanes[q][l]);
            orthogonal_to_round_off(&r).then_some(r)
        })
    }
}

#[inline(always)]
fn cofactor_lanes<const L: usize>(x: &[[f64; L]; 9]) -> ([[f64; L]; 9], [f64; L]) {
    let mut c = [[0.0; L]; 9];
    let mut det = [0.0; L];
    for l in 0..L {
        c[0][l] = x[4][l] * x[8][l] - x[5][l] * x[7][l];
        c[1][l] = x[5][l] * x[6][l] - x[3][l] * x[8][l];
        c[2][l] = x[3][l] * x[7][l] - x[4][l] * x[6][l];
        c[3][l] = x[2][l] * x[7][l] - x[1][l] * x[8][l];
        c[4][l] = x[0][l] * x[8][l] - x[2][l] * x[6][l];
        c[5][l] = x[1][l] * x[6][l] - x[0][l] * x[7][l];
        c[6][l] = x[1][l] * x[5][l] - x[2][l] * x[4][l];
        c[7][l] = x[2][l] * x[3][l] - x[0][l] * x[5][l];
        c[8][l] = x[0][l] * x[4][l] - x[1][l] * x[3][l];
        det[l] = x[0][l] * c[0][l] + x[1][l] * c[1][l] + x[2][l] * c[2][l];
    }
    (c, det)
}

#[inline(always)]
fn norm2_lanes<const L: usize>(x: &[[f64; L]; 9]) -> [f64; L] {
    let mut n = [0.0; L];
    for q in 0..9 {
        for l in 0..L {
            n[l] += x[q][l] * x[q][l];
        }
    }
    n
}

/// Replaces every matrix (row-major) by its polar rotation ([`polar_rotation`], the same
/// bits), eight at a time through [`polar_rotation_newton_lanes`] (its AVX-512 path
/// where available).
pub fn polar_rotations(ms: &mut [[f64; 9]]) {
    for group in ms.chunks_mut(8) {
        let n = group.len();
        let f: [[f64; 9]; 8] = std::array::from_fn(|l| group[l.min(n - 1)]);
        let fast = polar_rotation_newton_lanes(&f);
        for l in 0..n {
            group[l] = if !f[l].iter().all(|v| v.is_finite()) {
                [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
            } else {
                match fast[l] {
                    Some(r) => r,
                    None => to_rows(&polar_rotation_svd(&Matrix3::from_row_slice(&f[l]))),
                }
            };
        }
    }
}

/// A cell's frame at its centre: [`cell_rotations`]' result per cell.
#[derive(Debug, Clone, Copy)]
pub struct CellFrame {
    /// The polar rotation of `F` (row-major).
    pub rotation: [f64; 9],
    /// `det F ≤ 0` (or not finite).
    pub inverted: bool,
    /// `‖Rᵀ F − I‖_F`, the size of the cell's stretch (the Biot strain `U − I`): 0 for a
    /// rigid motion, 0.1 for 10 % stretch along one axis (infinite where `F` is not finite).
    pub strain: f64,
}

/// `‖Rᵀ F − I‖_F` for row-major `R`, `F`.
#[inline]
pub fn stretch_norm(r: &[f64; 9], f: &[f64; 9]) -> f64 {
    let mut s = 0.0;
    for i in 0..3 {
        for j in 0..3 {
            let u = r[i] * f[j] + r[3 + i] * f[3 + j] + r[6 + i] * f[6 + j] - if i == j { 1.0 } else { 0.0 };
            s += u * u;
        }
    }
    s.sqrt()
}

/// [`cell_rotation`](super::cell_rotation) of `L` cells at once (the same bits, see
/// [`polar_rotation_newton_lanes`]), with each cell's strain.
pub fn cell_rotations<const L: usize>(u: &[[f64; 24]; L], h: f64) -> [CellFrame; L] {
    let f: [[f64; 9]; L] = std::array::from_fn(|l| centre_gradient_rows(&u[l], h));
    let fast = polar_rotation_newton_lanes(&f);
    std::array::from_fn(|l| {
        let (_, det) = cofactor(&f[l]);
        let r = if !f[l].iter().all(|v| v.is_finite()) {
            [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
        } else {
            match fast[l] {
                Some(r) => r,
                None => to_rows(&polar_rotation_svd(&Matrix3::from_row_slice(&f[l]))),
            }
        };
        let strain = if f[l].iter().all(|v| v.is_finite()) { stretch_norm(&r, &f[l]) } else { f64::INFINITY };
        CellFrame { rotation: r, inverted: !(det > 0.0), strain }
    })
}

/// The former Newton path (kept for the comparison test).
#[cfg(test)]
pub(super) fn polar_rotation_reference(f: &Matrix3<f64>) -> Matrix3<f64> {
    // Fast path: scaled Newton iteration X ← ½(γX + (γX)⁻ᵀ), γ = |det X|^(-1/3)
    // (Higham), for cells far from inversion; it converges quadratically to R and has the
    // exact rotation as a fixed point.
    let det = f.determinant();
    let norm = f.norm();
    if det > 1e-2 * norm * norm * norm / (3.0f64 * 3.0f64.sqrt()) {
        let mut x = *f;
        for _ in 0..30 {
            let d = x.determinant();
            let Some(inv) = x.try_inverse() else { break };
            let g = d.abs().powf(-1.0 / 3.0);
            let next = 0.5 * (g * x + inv.transpose() / g);
            let diff = (next - x).norm();
            x = next;
            if diff < 1e-15 {
                break;
            }
        }
        let ortho = (x.transpose() * x - Matrix3::identity()).norm();
        if ortho < 1e-12 && x.determinant() > 0.0 {
            return x;
        }
    }
    polar_rotation_svd(f)
}

/// `R = U Vᵀ` from the SVD, with the sign fix for `det < 0`.
pub fn polar_rotation_svd(f: &Matrix3<f64>) -> Matrix3<f64> {
    let svd = f.svd(true, true);
    let (Some(mut u), Some(vt)) = (svd.u, svd.v_t) else { return Matrix3::identity() };
    let r = u * vt;
    if r.determinant() >= 0.0 {
        return r;
    }
    let mut k = 0;
    for i in 1..3 {
        if svd.singular_values[i] < svd.singular_values[k] {
            k = i;
        }
    }
    for i in 0..3 {
        u[(i, k)] = -u[(i, k)];
    }
    u * vt
}
