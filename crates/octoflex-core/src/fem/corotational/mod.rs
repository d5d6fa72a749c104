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

mod polar;
#[cfg(test)]
mod tests;

use polar::cofactor;
pub use polar::{CellFrame, cell_rotations, polar_rotation, polar_rotation_newton, polar_rotation_newton_lanes, polar_rotation_svd, polar_rotations, stretch_norm};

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
