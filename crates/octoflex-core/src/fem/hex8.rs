//! The 8-node trilinear hexahedron on a cube of side `h`.
//!
//! Local node `a = ix + 2 iy + 4 iz` (`ix, iy, iz ∈ {0, 1}`) sits at natural coordinates
//! `ξ_a = (2ix − 1, 2iy − 1, 2iz − 1)`; shape functions
//! `N_a(r,s,t) = (1 + ξ_a r)(1 + ξ_a s)(1 + ξ_a t) / 8` (the paper's `h_i`).
//! DOFs are ordered node-major: `3a + c` for component `c`.
//!
//! With 2×2×2 Gauss quadrature, `K = ∫ Bᵀ C B det J` and `M = ∫ ρ Hᵀ H det J`.
//! For a cube of side `h`, `∂N/∂x = (2/h) ∂N/∂ξ` and `det J = (h/2)³`, so
//! `K_e(h) = h K_e(1)` and `M_e(h) = h³ M_e(1)`: one reference matrix serves every cell of
//! every level, scaled by `h` and by the cell's fill ratio.
//! `K_e(1)` is linear in the Lamé parameters: `K_e(1) = λ K_λ + μ K_μ`.

use nalgebra::{SMatrix, SVector};

/// 24×24 element matrix.
pub type ElementMatrix = SMatrix<f64, 24, 24>;

/// Natural coordinate sign of node `a` along `axis`.
#[inline]
pub fn node_sign(a: usize, axis: usize) -> f64 {
    if (a >> axis) & 1 == 1 { 1.0 } else { -1.0 }
}

/// The 2-point Gauss abscissae `±1/√3` (weights 1).
pub const GAUSS_1D: [f64; 2] = [-0.577_350_269_189_625_8, 0.577_350_269_189_625_8];

/// Shape function values `N_a(ξ)` at natural point `p ∈ [−1,1]³`.
#[inline]
pub fn shape(p: [f64; 3]) -> [f64; 8] {
    let mut n = [0.0; 8];
    for (a, na) in n.iter_mut().enumerate() {
        *na = (1.0 + node_sign(a, 0) * p[0]) * (1.0 + node_sign(a, 1) * p[1]) * (1.0 + node_sign(a, 2) * p[2]) / 8.0;
    }
    n
}

/// Natural-coordinate gradients `∂N_a/∂ξ` at `p`.
#[inline]
pub fn shape_gradients(p: [f64; 3]) -> [[f64; 3]; 8] {
    let mut g = [[0.0; 3]; 8];
    for (a, ga) in g.iter_mut().enumerate() {
        let f = [1.0 + node_sign(a, 0) * p[0], 1.0 + node_sign(a, 1) * p[1], 1.0 + node_sign(a, 2) * p[2]];
        ga[0] = node_sign(a, 0) * f[1] * f[2] / 8.0;
        ga[1] = f[0] * node_sign(a, 1) * f[2] / 8.0;
        ga[2] = f[0] * f[1] * node_sign(a, 2) / 8.0;
    }
    g
}

/// Strain–displacement matrix `B` (6×24, Voigt order xx, yy, zz, xy, yz, zx with
/// engineering shear) from physical gradients `dN/dx` of 8 functions.
pub fn strain_displacement(grad: &[[f64; 3]; 8]) -> SMatrix<f64, 6, 24> {
    let mut b = SMatrix::<f64, 6, 24>::zeros();
    for a in 0..8 {
        let [gx, gy, gz] = grad[a];
        let c = 3 * a;
        b[(0, c)] = gx;
        b[(1, c + 1)] = gy;
        b[(2, c + 2)] = gz;
        b[(3, c)] = gy;
        b[(3, c + 1)] = gx;
        b[(4, c + 1)] = gz;
        b[(4, c + 2)] = gy;
        b[(5, c)] = gz;
        b[(5, c + 2)] = gx;
    }
    b
}

/// Isotropic elasticity matrix `C` (6×6, Voigt, engineering shear).
pub fn elasticity_matrix(lambda: f64, mu: f64) -> SMatrix<f64, 6, 6> {
    let mut c = SMatrix::<f64, 6, 6>::zeros();
    for i in 0..3 {
        for j in 0..3 {
            c[(i, j)] = lambda;
        }
        c[(i, i)] += 2.0 * mu;
        c[(i + 3, i + 3)] = mu;
    }
    c
}

/// Unit-cube stiffness `K_e(1)` for Lamé parameters `(λ, μ)`, 2×2×2 Gauss.
pub fn unit_stiffness(lambda: f64, mu: f64) -> ElementMatrix {
    let c = elasticity_matrix(lambda, mu);
    let h = 1.0;
    let det_j = (h / 2.0f64).powi(3);
    let mut k = ElementMatrix::zeros();
    for &r in &GAUSS_1D {
        for &s in &GAUSS_1D {
            for &t in &GAUSS_1D {
                let g = shape_gradients([r, s, t]);
                let mut gx = [[0.0; 3]; 8];
                for a in 0..8 {
                    for d in 0..3 {
                        gx[a][d] = g[a][d] * 2.0 / h;
                    }
                }
                let b = strain_displacement(&gx);
                k += b.transpose() * c * b * det_j;
            }
        }
    }
    k
}

/// Unit-cube consistent mass `M_e(1)` for density 1 (exact with 2×2×2 Gauss).
pub fn unit_mass() -> ElementMatrix {
    let det_j = 0.125;
    let mut m = ElementMatrix::zeros();
    for &r in &GAUSS_1D {
        for &s in &GAUSS_1D {
            for &t in &GAUSS_1D {
                let n = shape([r, s, t]);
                for a in 0..8 {
                    for b in 0..8 {
                        let v = n[a] * n[b] * det_j;
                        for c in 0..3 {
                            m[(3 * a + c, 3 * b + c)] += v;
                        }
                    }
                }
            }
        }
    }
    m
}

/// Gravity load of a unit cube of density 1: `∫ N_a g dV = g / 8` per node.
pub fn unit_body_force(g: [f64; 3]) -> SVector<f64, 24> {
    let mut f = SVector::<f64, 24>::zeros();
    for a in 0..8 {
        for c in 0..3 {
            f[3 * a + c] = g[c] / 8.0;
        }
    }
    f
}

/// Reference matrices of one material: every cell uses `fill · h · K1` and
/// `fill · ρ · h³ · M1`.
#[derive(Clone, Debug)]
pub struct ReferenceElement {
    /// `K_e(1)` for this material.
    pub k1: ElementMatrix,
    /// `M_e(1)` for density 1.
    pub m1: ElementMatrix,
    /// The Lamé parameters of `k1`.
    pub lambda: f64,
    pub mu: f64,
}

impl ReferenceElement {
    pub fn new(lambda: f64, mu: f64) -> Self {
        Self { k1: unit_stiffness(lambda, mu), m1: unit_mass(), lambda, mu }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stiffness_is_symmetric_with_six_rigid_modes() {
        let k = unit_stiffness(1.0, 1.0);
        assert!((k - k.transpose()).norm() < 1e-12);
        let eig = k.symmetric_eigenvalues();
        let zeros = eig.iter().filter(|e| e.abs() < 1e-10).count();
        assert_eq!(zeros, 6, "trilinear hex with full integration has exactly 6 rigid modes");
        assert!(eig.iter().all(|&e| e > -1e-10));
    }

    #[test]
    fn mass_sums_to_volume() {
        let m = unit_mass();
        let total: f64 = (0..24).map(|i| (0..24).map(|j| m[(i, j)]).sum::<f64>()).sum();
        assert!((total - 3.0).abs() < 1e-13); // 3 components × volume 1
    }

    #[test]
    fn shape_functions_partition_unity() {
        use crate::geometry::lattice::trilinear_weights;
        let n = shape([0.3, -0.2, 0.7]);
        assert!((n.iter().sum::<f64>() - 1.0).abs() < 1e-15);
        let w = trilinear_weights([0.1, 0.5, 0.9]);
        assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-15);
    }
}
