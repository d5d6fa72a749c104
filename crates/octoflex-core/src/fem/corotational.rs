//! Corotational hexahedron (Nesme et al. 2005; SOFA's `HexahedronFEMForceField`,
//! method "polar"): element-level kernels.
//!
//! A cell with rest corners `X_a` (an axis-aligned cube of side `h`) and current corners
//! `x_a = X_a + u_a` is given one rotation `R`, the rotational factor of the polar
//! decomposition of the deformation gradient at its centre,
//!
//! ```text
//! F = Σ_a x_a ⊗ ∇_X N_a(0),   ∇_X N_a(0) = ξ_a / (4h),   F = R S  (S symmetric),
//! ```
//!
//! computed from the SVD `F = U Σ Vᵀ` as `R = U Vᵀ`, with the column of `U` of the
//! smallest singular value negated when `det(U Vᵀ) < 0`: `R` is then a proper rotation
//! even for an inverted (or collapsed) cell, and never NaN for finite corners.
//!
//! The linear element is evaluated in the rotated frame:
//!
//! ```text
//! d_a   = Rᵀ (x_a − x_0) − (X_a − X_0)                 (local displacement, per node)
//! f_int = w R K1 d                                     (w = fill · h)
//! E_el  = ½ w dᵀ K1 d
//! T     = w R K1 Rᵀ                                    (tangent, rotation held fixed)
//! ```
//!
//! (`K1` annihilates translations, so subtracting corner 0 only removes round-off.)
//! For a rigid motion `x = Q X + t`, `F = Q`, `R = Q`, `d = 0`: zero force to round-off.
//! Here `R` is block-diagonal over the 8 nodes (`R ⊗ I₈`).

use super::hex8::{node_sign, ElementMatrix};
use nalgebra::Matrix3;

/// Deformation gradient at the cell centre from the nodal displacements (24, node-major)
/// of a cube of side `h`: `F = I + Σ_a u_a ⊗ ξ_a / (4h)`.
#[inline]
pub fn centre_gradient(u: &[f64; 24], h: f64) -> Matrix3<f64> {
    let mut f = Matrix3::identity();
    let s = 1.0 / (4.0 * h);
    for a in 0..8 {
        for j in 0..3 {
            let g = node_sign(a, j) * s;
            for i in 0..3 {
                f[(i, j)] += u[3 * a + i] * g;
            }
        }
    }
    f
}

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
fn cofactor(x: &[f64; 9]) -> ([f64; 9], f64) {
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
/// where available: the corotated levels' sums at Nmax 5, 0.19 -> 0.145 ms a refresh).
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

/// [`cell_rotation`] of `L` cells at once (the same bits, see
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
fn polar_rotation_reference(f: &Matrix3<f64>) -> Matrix3<f64> {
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

/// Row-major 3×3 of a rotation (the storage of per-cell rotations).
#[inline]
pub fn to_rows(r: &Matrix3<f64>) -> [f64; 9] {
    [r[(0, 0)], r[(0, 1)], r[(0, 2)], r[(1, 0)], r[(1, 1)], r[(1, 2)], r[(2, 0)], r[(2, 1)], r[(2, 2)]]
}

/// `y = R x` for a row-major `R`.
#[inline(always)]
pub fn rot(r: &[f64; 9], x: [f64; 3]) -> [f64; 3] {
    [
        r[0] * x[0] + r[1] * x[1] + r[2] * x[2],
        r[3] * x[0] + r[4] * x[1] + r[5] * x[2],
        r[6] * x[0] + r[7] * x[1] + r[8] * x[2],
    ]
}

/// `y = Rᵀ x` for a row-major `R`.
#[inline(always)]
pub fn rot_t(r: &[f64; 9], x: [f64; 3]) -> [f64; 3] {
    [
        r[0] * x[0] + r[3] * x[1] + r[6] * x[2],
        r[1] * x[0] + r[4] * x[1] + r[7] * x[2],
        r[2] * x[0] + r[5] * x[1] + r[8] * x[2],
    ]
}

/// Rotation, local displacement `d`, force `w R K1 d` and energy `½ w dᵀ K1 d` of one
/// cell of side `h`, weight `w = fill · h`, nodal displacements `u` (24, node-major).
pub fn element(k1: &ElementMatrix, u: &[f64; 24], h: f64, w: f64) -> ([f64; 9], [f64; 24], f64) {
    let (r, _) = cell_rotation(u, h);
    element_with_rotation(k1, u, h, w, &r)
}

/// Deformation gradient at the centre (row-major), as [`centre_gradient`].
#[inline]
pub fn centre_gradient_rows(u: &[f64; 24], h: f64) -> [f64; 9] {
    let mut f = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
    let s = 1.0 / (4.0 * h);
    for a in 0..8 {
        for j in 0..3 {
            let g = node_sign(a, j) * s;
            for i in 0..3 {
                f[3 * i + j] += u[3 * a + i] * g;
            }
        }
    }
    f
}

/// The cell's rotation (row-major) and whether it is inverted (`det F ≤ 0` at the
/// centre), from one evaluation of `F`.
#[inline]
pub fn cell_rotation(u: &[f64; 24], h: f64) -> ([f64; 9], bool) {
    let f = centre_gradient_rows(u, h);
    let (_, det) = cofactor(&f);
    let r = if !f.iter().all(|v| v.is_finite()) {
        [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    } else {
        match polar_rotation_newton(&f) {
            Some(r) => r,
            None => to_rows(&polar_rotation_svd(&Matrix3::from_row_slice(&f))),
        }
    };
    (r, !(det > 0.0))
}

/// As [`element`] with the rotation given.
#[inline]
pub fn element_with_rotation(k1: &ElementMatrix, u: &[f64; 24], h: f64, w: f64, r: &[f64; 9]) -> ([f64; 9], [f64; 24], f64) {
    let r = *r;
    let mut d = [0.0; 24];
    for a in 1..8 {
        // x_a − x_0 = (X_a − X_0) + u_a − u_0
        let rest = [h * ((a & 1) as f64), h * (((a >> 1) & 1) as f64), h * (((a >> 2) & 1) as f64)];
        let dx = [rest[0] + u[3 * a] - u[0], rest[1] + u[3 * a + 1] - u[1], rest[2] + u[3 * a + 2] - u[2]];
        let l = rot_t(&r, dx);
        for c in 0..3 {
            d[3 * a + c] = l[c] - rest[c];
        }
    }
    let mut kd = [0.0; 24];
    let ks = k1.as_slice();
    for j in 3..24 {
        let dj = d[j];
        let col = &ks[24 * j..24 * j + 24];
        for i in 0..24 {
            kd[i] += col[i] * dj;
        }
    }
    let energy = 0.5 * w * (0..24).map(|i| d[i] * kd[i]).sum::<f64>();
    let mut f = [0.0; 24];
    for a in 0..8 {
        let g = rot(&r, [kd[3 * a], kd[3 * a + 1], kd[3 * a + 2]]);
        for c in 0..3 {
            f[3 * a + c] = w * g[c];
        }
    }
    (r, f, energy)
}

/// Block `(a, b)` of the rotated tangent `w R K1_ab Rᵀ` (row-major 3×3).
#[inline]
pub fn rotated_block(k1: &ElementMatrix, r: &[f64; 9], a: usize, b: usize, w: f64) -> [f64; 9] {
    // t = K_ab Rᵀ, then R t
    let mut t = [0.0; 9];
    for p in 0..3 {
        for q in 0..3 {
            let mut s = 0.0;
            for k in 0..3 {
                s += k1[(3 * a + p, 3 * b + k)] * r[3 * q + k];
            }
            t[3 * p + q] = s;
        }
    }
    let mut o = [0.0; 9];
    for p in 0..3 {
        for q in 0..3 {
            let mut s = 0.0;
            for k in 0..3 {
                s += r[3 * p + k] * t[3 * k + q];
            }
            o[3 * p + q] = w * s;
        }
    }
    o
}

/// Consistent tangent of the corotational force, symmetrised and projected to positive
/// semi-definite, in the global frame: `R⊗ Π(sym(w K1 + C)) R⊗ᵀ` with
///
/// ```text
/// C = (w K1 Y − F̃) A⁻¹ L,    A = tr(S) I − S,  S = Rᵀ F,
/// Y = [[y_a]×]_a,  y_a = Rᵀ(x_a − x_0),   F̃ = [[f̃_a]×]_a,  f̃ = w K1 d,
/// L = [[n_1]×, …, [n_8]×],  n_a = ξ_a / (4h),
/// ```
///
/// from `δR = R [ω]×`, `A ω = Σ_a n_a × (Rᵀ δx_a)` (the skew part of `Rᵀ δF`), so
/// `δf̃ = w K1 (Rᵀδx) + w K1 Y ω − F̃ ω`. `C` is the change of the rotation that
/// `R K Rᵀ` ignores; without it Newton on the static problem converges only linearly and
/// stalls at large rotations. `C` is not symmetric (the corotational force is the
/// gradient of `½ dᵀK d` only up to O(strain²)); its symmetric part is used, optionally
/// projected (negative eigenvalues clamped). Stressed elements have negative
/// eigenvalues in their rotation modes that cancel in the assembled matrix of a stable
/// equilibrium, so the projection removes exactly the part Newton needs: the solver
/// uses the unprojected matrix and falls back to `R K Rᵀ` when it is not definite.
pub fn consistent_tangent(k1: &ElementMatrix, u: &[f64; 24], h: f64, w: f64, project: bool) -> ElementMatrix {
    let (kl, r) = consistent_tangent_local(k1, u, h, w);
    let mut kl = 0.5 * (kl + kl.transpose());
    if !project {
        return to_global(&kl, &r);
    }
    let eig = kl.symmetric_eigen();
    if eig.eigenvalues.iter().any(|&l| l < 0.0) {
        let mut v = eig.eigenvectors;
        for k in 0..24 {
            let l = eig.eigenvalues[k].max(0.0);
            for i in 0..24 {
                v[(i, k)] *= l.sqrt();
            }
        }
        kl = v * v.transpose();
    }
    to_global(&kl, &r)
}

/// `R⊗ K R⊗ᵀ` of a local element matrix.
pub fn to_global(kl: &ElementMatrix, r: &[f64; 9]) -> ElementMatrix {
    let mut out = ElementMatrix::zeros();
    for a in 0..8 {
        for b in 0..8 {
            let blk = rotated_block(kl, r, a, b, 1.0);
            for p in 0..3 {
                for q in 0..3 {
                    out[(3 * a + p, 3 * b + q)] = blk[3 * p + q];
                }
            }
        }
    }
    out
}

/// The exact (non-symmetric) local Jacobian `w K1 + C` and the rotation.
pub fn consistent_tangent_local(k1: &ElementMatrix, u: &[f64; 24], h: f64, w: f64) -> (ElementMatrix, [f64; 9]) {
    let f = centre_gradient(u, h);
    let rm = polar_rotation(&f);
    let r = to_rows(&rm);
    let s = rm.transpose() * f;
    let s = 0.5 * (s + s.transpose());
    let a = Matrix3::identity() * s.trace() - s;
    let Some(a_inv) = a.try_inverse() else {
        return (w * k1, r);
    };
    // Local positions y, local displacement d, local force f̃ = w K1 d.
    let mut y = [0.0; 24];
    let mut d = [0.0; 24];
    for n in 1..8 {
        let rest = [h * ((n & 1) as f64), h * (((n >> 1) & 1) as f64), h * (((n >> 2) & 1) as f64)];
        let dx = [rest[0] + u[3 * n] - u[0], rest[1] + u[3 * n + 1] - u[1], rest[2] + u[3 * n + 2] - u[2]];
        let l = rot_t(&r, dx);
        for c in 0..3 {
            y[3 * n + c] = l[c];
            d[3 * n + c] = l[c] - rest[c];
        }
    }
    let dv = nalgebra::SVector::<f64, 24>::from_column_slice(&d);
    let ft = w * (k1 * dv);
    let cross = |v: [f64; 3]| Matrix3::new(0.0, -v[2], v[1], v[2], 0.0, -v[0], -v[1], v[0], 0.0);
    let mut ymat = nalgebra::SMatrix::<f64, 24, 3>::zeros();
    let mut fmat = nalgebra::SMatrix::<f64, 24, 3>::zeros();
    let mut lmat = nalgebra::SMatrix::<f64, 3, 24>::zeros();
    let s4 = 1.0 / (4.0 * h);
    for n in 0..8 {
        let yc = cross([y[3 * n], y[3 * n + 1], y[3 * n + 2]]);
        let fc = cross([ft[3 * n], ft[3 * n + 1], ft[3 * n + 2]]);
        let nc = cross([node_sign(n, 0) * s4, node_sign(n, 1) * s4, node_sign(n, 2) * s4]);
        for p in 0..3 {
            for q in 0..3 {
                ymat[(3 * n + p, q)] = yc[(p, q)];
                fmat[(3 * n + p, q)] = fc[(p, q)];
                lmat[(p, 3 * n + q)] = nc[(p, q)];
            }
        }
    }
    let umat = w * (k1 * ymat) - fmat;
    let c = umat * (a_inv * lmat);
    (w * k1 + c, r)
}

/// `R⊗ (w K1) R⊗ᵀ` as a dense element matrix.
pub fn rotated_matrix(k1: &ElementMatrix, r: &[f64; 9], w: f64) -> ElementMatrix {
    let mut out = ElementMatrix::zeros();
    for a in 0..8 {
        for b in 0..8 {
            let blk = rotated_block(k1, r, a, b, w);
            for p in 0..3 {
                for q in 0..3 {
                    out[(3 * a + p, 3 * b + q)] = blk[3 * p + q];
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fem::hex8::unit_stiffness;
    use nalgebra::{Rotation3, Unit, Vector3};

    /// The lane-batched rotations are the scalar ones bit for bit, on mild, large,
    /// nearly inverted, inverted and non-finite cells mixed in one batch.
    #[test]
    fn cell_rotations_in_lanes_equal_the_scalar_ones_bitwise() {
        let h = 0.01;
        let mut rnd = crate::test_scenes::xorshift(0x9e3779b97f4a7c15);
        let mut cells: Vec<[f64; 24]> = Vec::new();
        for k in 0..400 {
            let q = Rotation3::from_euler_angles(6.0 * rnd(), 6.0 * rnd(), 6.0 * rnd()).into_inner();
            let amp = [0.02, 0.3, 0.9, 2.0][k % 4];
            let mut u = [0.0; 24];
            for a in 0..8 {
                let x = Vector3::new(h * ((a & 1) as f64), h * (((a >> 1) & 1) as f64), h * (((a >> 2) & 1) as f64));
                let y = q * x;
                for d in 0..3 {
                    u[3 * a + d] = y[d] - x[d] + amp * h * rnd();
                }
            }
            cells.push(u);
        }
        // Flattened (inverted) and non-finite cells.
        let mut flat = [0.0; 24];
        for a in 0..8 {
            flat[3 * a + 2] = -h * (((a >> 2) & 1) as f64) * 1.5;
        }
        cells.push(flat);
        let mut bad = cells[3];
        bad[7] = f64::NAN;
        cells.push(bad);
        cells.push(cells[1]);
        cells.push(cells[2]);
        for chunk in cells.chunks_exact(4) {
            let group: [[f64; 24]; 4] = std::array::from_fn(|l| chunk[l]);
            let lanes = cell_rotations(&group, h);
            for l in 0..4 {
                let (r, inv) = cell_rotation(&group[l], h);
                assert_eq!(lanes[l].inverted, inv);
                assert!(r.iter().zip(&lanes[l].rotation).all(|(a, b)| a.to_bits() == b.to_bits()), "{r:?} vs {:?}", lanes[l].rotation);
            }
        }
    }

    /// A cell's strain `‖Rᵀ F − I‖` is zero for a rigid motion (any rotation, up to 180°,
    /// and a translation), the stretch for a rotated uniaxial stretch, infinite where `F`
    /// is not finite.
    #[test]
    fn cell_strain_is_zero_for_rigid_motions_and_the_stretch_otherwise() {
        let h = 0.05;
        let corner = |a: usize| [0, 1, 2].map(|d| h * ((a >> d) & 1) as f64);
        let cell = |f: &Matrix3<f64>, t: [f64; 3]| -> [f64; 24] {
            let mut u = [0.0; 24];
            for a in 0..8 {
                let x = nalgebra::Vector3::from(corner(a));
                let y = f * x;
                for d in 0..3 {
                    u[3 * a + d] = y[d] - x[d] + t[d];
                }
            }
            u
        };
        let q = |k: usize| Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(nalgebra::Vector3::new(0.3, -1.0 + 0.4 * k as f64, 0.8)), 0.4 * k as f64 + if k == 7 { 0.19 } else { 0.0 }).into_inner();
        let mut group = [[0.0; 24]; 8];
        for k in 0..8 {
            group[k] = cell(&q(k), [0.1 * k as f64, -2.0, 0.5]);
        }
        for frame in cell_rotations(&group, h) {
            assert!(frame.strain < 1e-12, "rigid: {}", frame.strain);
            assert!(!frame.inverted);
        }
        for k in 0..8 {
            let s = Matrix3::from_diagonal(&nalgebra::Vector3::new(1.0 + 0.02 * k as f64, 1.0, 1.0));
            group[k] = cell(&(q(k) * s), [0.0; 3]);
        }
        group[7][4] = f64::NAN;
        let frames = cell_rotations(&group, h);
        for k in 0..7 {
            assert!((frames[k].strain - 0.02 * k as f64).abs() < 1e-12, "stretch {}: {}", 0.02 * k as f64, frames[k].strain);
        }
        assert_eq!(frames[7].strain, f64::INFINITY);
    }

    #[test]
    fn polar_rotations_of_a_slice_equal_polar_rotation_bitwise() {
        let mut ms: Vec<[f64; 9]> = (0..23)
            .map(|k| {
                let q = Rotation3::from_euler_angles(0.7 * k as f64, -0.3 * k as f64, 1.1).into_inner();
                let s = Matrix3::new(1.0 + 0.1 * k as f64, 0.2, 0.0, 0.2, 0.9, 0.05, 0.0, 0.05, if k == 5 { -0.3 } else { 1.1 });
                to_rows(&(q * s))
            })
            .collect();
        ms[7] = [0.0; 9];
        ms[9][4] = f64::INFINITY;
        let want: Vec<[f64; 9]> = ms.iter().map(|m| to_rows(&polar_rotation(&Matrix3::from_row_slice(m)))).collect();
        polar_rotations(&mut ms);
        for (g, w) in ms.iter().zip(&want) {
            assert!(g.iter().zip(w).all(|(a, b)| a.to_bits() == b.to_bits()), "{g:?} vs {w:?}");
        }
    }

    /// The lane paths (8 lanes: AVX-512 where the CPU has it; 4 lanes: the portable loop)
    /// give the scalar Newton's bits and its verdicts (None where it gives up) on strongly
    /// stretched, nearly inverted, inverted, zero and non-finite matrices.
    #[test]
    fn newton_lanes_give_the_bits_of_the_scalar_newton() {
        let mut ms: Vec<[f64; 9]> = (0..48)
            .map(|k| {
                let q = Rotation3::from_euler_angles(0.37 * k as f64, -0.21 * k as f64, 0.9 + 0.05 * k as f64).into_inner();
                let t = k as f64 / 48.0;
                let s = Matrix3::new(0.2 + 3.0 * t, 0.3 * t, -0.1, 0.3 * t, 1.0 - 0.5 * t, 0.05, -0.1, 0.05, 0.01 + 2.0 * (1.0 - t));
                to_rows(&(q * s))
            })
            .collect();
        ms[5][8] = -ms[5][8];
        ms[11] = [0.0; 9];
        ms[17][4] = f64::NAN;
        ms[23][0] = f64::INFINITY;
        ms[29] = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1e-9];
        let want: Vec<Option<[f64; 9]>> = ms.iter().map(polar_rotation_newton).collect();
        assert!(want.iter().filter(|w| w.is_none()).count() >= 4 && want.iter().filter(|w| w.is_some()).count() >= 30);
        let same = |g: &Option<[f64; 9]>, w: &Option<[f64; 9]>| match (g, w) {
            (Some(g), Some(w)) => g.iter().zip(w).all(|(a, b)| a.to_bits() == b.to_bits()),
            (None, None) => true,
            _ => false,
        };
        for (k, group) in ms.chunks_exact(8).enumerate() {
            let got = polar_rotation_newton_lanes::<8>(&std::array::from_fn(|l| group[l]));
            for l in 0..8 {
                assert!(same(&got[l], &want[8 * k + l]), "8 lanes, matrix {}", 8 * k + l);
            }
        }
        for (k, group) in ms.chunks_exact(4).enumerate() {
            let got = polar_rotation_newton_lanes::<4>(&std::array::from_fn(|l| group[l]));
            for l in 0..4 {
                assert!(same(&got[l], &want[4 * k + l]), "4 lanes, matrix {}", 4 * k + l);
            }
        }
    }

    #[test]
    fn polar_of_a_rotation_is_itself_and_inversion_gives_a_rotation() {
        for (axis, angle) in [([1.0, 2.0, 3.0], 0.3), ([0.0, 0.0, 1.0], std::f64::consts::PI), ([1.0, -1.0, 0.5], 3.1)] {
            let q = Rotation3::from_axis_angle(&Unit::new_normalize(Vector3::from(axis)), angle).into_inner();
            assert!((polar_rotation(&q) - q).norm() < 1e-13);
            let s = Matrix3::new(2.0, 0.1, 0.0, 0.1, 0.5, 0.0, 0.0, 0.0, 1.3);
            assert!((polar_rotation(&(q * s)) - q).norm() < 1e-12);
            // Inverted: F = Q diag(1, 1, -0.2) has det < 0; R must still be a rotation.
            let r = polar_rotation(&(q * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, -0.2))));
            assert!((r.transpose() * r - Matrix3::identity()).norm() < 1e-12);
            assert!((r.determinant() - 1.0).abs() < 1e-12);
        }
        let r = polar_rotation(&Matrix3::zeros());
        assert!(r.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn consistent_tangent_matches_finite_differences_where_symmetric() {
        // Compare the symmetrised exact Jacobian with finite differences of the force: the
        // symmetric part of the FD Jacobian must match (before projection, so use a state
        // where the tangent is definite apart from the rigid modes).
        let k1 = unit_stiffness(1.0, 1.0);
        let h = 1.0;
        let q = Rotation3::from_axis_angle(&Unit::new_normalize(Vector3::new(0.3, -0.5, 0.8)), 0.9).into_inner();
        let mut u = [0.0; 24];
        for a in 0..8 {
            let x = Vector3::new((a & 1) as f64, ((a >> 1) & 1) as f64, ((a >> 2) & 1) as f64);
            let y = q * (x + 0.05 * Vector3::new((a as f64 * 1.7).sin(), (a as f64 * 2.3).cos(), (a as f64 * 0.7).sin()));
            for c in 0..3 {
                u[3 * a + c] = y[c] - x[c];
            }
        }
        let kt = consistent_tangent(&k1, &u, h, 1.0, false);
        let eps = 1e-6;
        let mut fd = ElementMatrix::zeros();
        for j in 0..24 {
            let (mut up, mut um) = (u, u);
            up[j] += eps;
            um[j] -= eps;
            let (_, fp, _) = element(&k1, &up, h, 1.0);
            let (_, fm, _) = element(&k1, &um, h, 1.0);
            for i in 0..24 {
                fd[(i, j)] = (fp[i] - fm[i]) / (2.0 * eps);
            }
        }
        let (kl, r) = consistent_tangent_local(&k1, &u, h, 1.0);
        let full = to_global(&kl, &r);
        let err_full = (full - fd).norm() / fd.norm();
        assert!(err_full < 1e-6, "exact Jacobian vs FD: {err_full}");
        let fd_sym = 0.5 * (fd + fd.transpose());
        let err = (kt - fd_sym).norm() / fd_sym.norm();
        let plain = (rotated_matrix(&k1, &to_rows(&polar_rotation(&centre_gradient(&u, h))), 1.0) - fd_sym).norm() / fd_sym.norm();
        assert!(err < 1e-6, "consistent tangent vs FD: {err} (R K R^T alone: {plain})");
        assert!(plain > 10.0 * err);
    }

    #[test]
    fn fast_polar_equals_the_reference_newton_and_the_svd() {
        let mut rnd = crate::test_scenes::xorshift(0x2545_f491_4f6c_dd1d);
        let mut fast = 0;
        for _ in 0..2000 {
            let q = Rotation3::from_axis_angle(&Unit::new_normalize(Vector3::new(rnd(), rnd(), rnd())), 6.0 * rnd()).into_inner();
            let a = 0.6 * Matrix3::from_fn(|_, _| rnd());
            let s = Matrix3::identity() + 0.5 * (a + a.transpose());
            let f = q * s;
            let r = polar_rotation(&f);
            let want = polar_rotation_svd(&f);
            assert!((r - want).norm() < 1e-10, "{f}: {r} vs {want}");
            assert!((r - polar_rotation_reference(&f)).norm() < 1e-12);
            assert!((r.transpose() * r - Matrix3::identity()).norm() < 1e-12);
            fast += polar_rotation_newton(&to_rows(&f)).is_some() as usize;
        }
        assert!(fast > 1000, "the Newton path served {fast} of 2000");
    }

    #[test]
    fn rigid_motion_gives_zero_force() {
        let k1 = unit_stiffness(1e4, 2e4);
        let h = 0.1;
        let q = Rotation3::from_axis_angle(&Unit::new_normalize(Vector3::new(0.3, -0.5, 0.8)), 2.5).into_inner();
        let mut u = [0.0; 24];
        for a in 0..8 {
            let x = Vector3::new(h * ((a & 1) as f64), h * (((a >> 1) & 1) as f64), h * (((a >> 2) & 1) as f64)) + Vector3::new(1.0, 2.0, 3.0);
            let y = q * x + Vector3::new(0.4, -0.2, 7.0);
            for c in 0..3 {
                u[3 * a + c] = y[c] - x[c];
            }
        }
        let (_, f, e) = element(&k1, &u, h, h);
        let fmax = f.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        assert!(fmax < 1e-9 * 2e4 * h * h, "force {fmax}");
        assert!(e.abs() < 1e-20);
    }
}
