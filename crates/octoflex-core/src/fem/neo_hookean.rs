//! Stable Neo-Hookean hexahedron (Smith, de Goes, Kim 2018, in the simplified form of
//! Kim & Eberle, *Dynamic Deformables*, 2022): element-level kernels.
//!
//! Energy density, with `I_C = tr(FᵀF) = ‖F‖²_F` and `J = det F`,
//!
//! ```text
//! Ψ(F) = μ/2 (I_C − 3) − μ (J − 1) + λ/2 (J − 1)²,      λ = λ_Lamé + μ,
//! P(F) = ∂Ψ/∂F = μ F + (λ (J − 1) − μ) ∂J/∂F,          ∂J/∂F = cof F = [f₁×f₂, f₂×f₀, f₀×f₁]
//! ∂²Ψ/∂F² = μ I₉ + λ g gᵀ + (λ (J − 1) − μ) H_J,        g = vec(cof F)
//! ```
//!
//! (`f_j` the columns of `F`, vectors column-major; `H_J = ∂²J/∂F²` has the blocks
//! `(0,1) = −[f₂]×`, `(0,2) = [f₁]×`, `(1,2) = −[f₀]×` and their transposes). The
//! reparametrisation `λ = λ_Lamé + μ` makes the linearisation at `F = I` exactly the
//! isotropic linear law of [`crate::fem::Material`], so small loads agree with `linear`.
//! `Ψ` has no logarithm: it is finite (and its gradient well defined) for inverted
//! (`J ≤ 0`) elements, which is what makes Newton robust through inversion.
//!
//! Element quantities integrate over the 2×2×2 Gauss points of the cube of side `h`
//! (weights `fill · h³/8`), `F = I + Σ_a u_a ⊗ ∇_X N_a`, `∇_X N_a = (2/h) ∂N_a/∂ξ`:
//!
//! ```text
//! E_el = Σ_g w_g Ψ(F_g),   f_int,(a,i) = Σ_g w_g Σ_j P_ij ∇_j N_a,
//! K_(a,i),(b,k) = Σ_g w_g Σ_jl ∇_j N_a [Π(∂²Ψ/∂F²)]_(3j+i),(3l+k) ∇_l N_b
//! ```
//!
//! where `Π` clamps negative eigenvalues of the 9×9 Hessian to zero (projected Newton):
//! the element tangent is then always symmetric positive semi-definite, so CG applies
//! anywhere, even through inversion. The pointwise Hessian is only semi-definite at
//! rest already (`μ I₉ − μ H_J` has zero eigenvalues), so the projection alters it under
//! any deformation; the Newton solver therefore switches to the exact (`Π = I`) tangent
//! near the solution, where the *global* Hessian of a stable equilibrium is positive
//! definite, and gets quadratic convergence (see `simulation/nonlinear.rs`).

use super::hex8::{shape_gradients, ElementMatrix, GAUSS_1D};
use nalgebra::{Matrix3, SMatrix, Vector3};

type Mat9 = SMatrix<f64, 9, 9>;

/// Stable Neo-Hookean parameters (`λ` is the reparametrised one, `λ_Lamé + μ`).
#[derive(Debug, Clone, Copy)]
pub struct NeoHookean {
    pub mu: f64,
    pub lambda: f64,
}

impl NeoHookean {
    /// From Lamé parameters of the linear law.
    pub fn from_lame(lambda: f64, mu: f64) -> Self {
        Self { mu, lambda: lambda + mu }
    }

    pub fn energy_density(&self, f: &Matrix3<f64>) -> f64 {
        let j = f.determinant();
        0.5 * self.mu * (f.norm_squared() - 3.0) - self.mu * (j - 1.0) + 0.5 * self.lambda * (j - 1.0) * (j - 1.0)
    }

    /// First Piola–Kirchhoff stress `P`.
    pub fn pk1(&self, f: &Matrix3<f64>) -> Matrix3<f64> {
        let j = f.determinant();
        self.mu * f + (self.lambda * (j - 1.0) - self.mu) * cofactor(f)
    }

    /// `∂²Ψ/∂F²` (9×9, column-major `vec`).
    pub fn hessian(&self, f: &Matrix3<f64>) -> Mat9 {
        let j = f.determinant();
        let c = cofactor(f);
        let g: SMatrix<f64, 9, 1> = SMatrix::from_iterator(c.iter().copied());
        let mut h = Mat9::identity() * self.mu + self.lambda * g * g.transpose();
        let s = self.lambda * (j - 1.0) - self.mu;
        let col = |k: usize| Vector3::new(f[(0, k)], f[(1, k)], f[(2, k)]);
        let (f0, f1, f2) = (col(0), col(1), col(2));
        let mut put = |bi: usize, bj: usize, v: &Vector3<f64>, sign: f64| {
            let x = v.cross_matrix() * (sign * s);
            for p in 0..3 {
                for q in 0..3 {
                    h[(3 * bi + p, 3 * bj + q)] += x[(p, q)];
                    h[(3 * bj + q, 3 * bi + p)] += x[(p, q)];
                }
            }
        };
        put(0, 1, &f2, -1.0);
        put(0, 2, &f1, 1.0);
        put(1, 2, &f0, -1.0);
        h
    }
}

/// `cof F = ∂ det F / ∂F` (columns `f₁×f₂, f₂×f₀, f₀×f₁`).
pub fn cofactor(f: &Matrix3<f64>) -> Matrix3<f64> {
    let col = |k: usize| Vector3::new(f[(0, k)], f[(1, k)], f[(2, k)]);
    let (f0, f1, f2) = (col(0), col(1), col(2));
    Matrix3::from_columns(&[f1.cross(&f2), f2.cross(&f0), f0.cross(&f1)])
}

/// Symmetric positive semi-definite projection: negative eigenvalues clamped to 0.
pub fn project_spd(h: &Mat9) -> Mat9 {
    let eig = h.symmetric_eigen();
    if eig.eigenvalues.iter().all(|&l| l >= 0.0) {
        return *h;
    }
    let mut out = Mat9::zeros();
    for k in 0..9 {
        let l = eig.eigenvalues[k];
        if l > 0.0 {
            let v = eig.eigenvectors.column(k);
            out += l * v * v.transpose();
        }
    }
    out
}

/// Physical shape gradients at the 8 Gauss points of a cube of side `h`.
pub fn gauss_gradients(h: f64) -> [[[f64; 3]; 8]; 8] {
    let mut out = [[[0.0; 3]; 8]; 8];
    let mut g = 0;
    for &t in &GAUSS_1D {
        for &s in &GAUSS_1D {
            for &r in &GAUSS_1D {
                let d = shape_gradients([r, s, t]);
                for a in 0..8 {
                    for k in 0..3 {
                        out[g][a][k] = d[a][k] * 2.0 / h;
                    }
                }
                g += 1;
            }
        }
    }
    out
}

/// The smallest `J = det F` over the Gauss points of a cell with nodal displacements `u`
/// (`grads` from [`gauss_gradients`]): the inversion test of [`element`] without the rest.
pub fn min_jacobian(grads: &[[[f64; 3]; 8]; 8], u: &[f64; 24]) -> f64 {
    grads.iter().map(|gn| deformation_gradient(gn, u).determinant()).fold(f64::INFINITY, f64::min)
}

/// `F = I + Σ_a u_a ⊗ ∇N_a` at one Gauss point.
fn deformation_gradient(gn: &[[f64; 3]; 8], u: &[f64; 24]) -> Matrix3<f64> {
    let mut f = Matrix3::identity();
    for a in 0..8 {
        for j in 0..3 {
            for i in 0..3 {
                f[(i, j)] += u[3 * a + i] * gn[a][j];
            }
        }
    }
    f
}

/// One element's energy, internal force, projected tangent (when asked) and the smallest
/// `J` over its Gauss points.
pub struct ElementState {
    pub energy: f64,
    pub force: [f64; 24],
    pub tangent: Option<Box<ElementMatrix>>,
    pub min_j: f64,
}

/// Evaluates a cell of side `h` and fill `fill` with nodal displacements `u`. With
/// `project`, the tangent is the projected (SPD) one, else the exact Hessian.
pub fn element(law: &NeoHookean, grads: &[[[f64; 3]; 8]; 8], u: &[f64; 24], h: f64, fill: f64, tangent: bool, project: bool) -> ElementState {
    let wg = fill * h * h * h / 8.0;
    let mut energy = 0.0;
    let mut force = [0.0; 24];
    let mut k = if tangent { Some(Box::new(ElementMatrix::zeros())) } else { None };
    let mut min_j = f64::INFINITY;
    for gn in grads {
        let f = deformation_gradient(gn, u);
        min_j = min_j.min(f.determinant());
        energy += wg * law.energy_density(&f);
        let p = law.pk1(&f);
        for a in 0..8 {
            for i in 0..3 {
                force[3 * a + i] += wg * (0..3).map(|j| p[(i, j)] * gn[a][j]).sum::<f64>();
            }
        }
        if let Some(k) = k.as_mut() {
            let hx = law.hessian(&f);
            let hp = if project { project_spd(&hx) } else { hx };
            // t[(3j+i), (b,k)] = Σ_l H[(3j+i),(3l+k)] ∇_l N_b
            let mut t = SMatrix::<f64, 9, 24>::zeros();
            for row in 0..9 {
                for b in 0..8 {
                    for kk in 0..3 {
                        t[(row, 3 * b + kk)] = (0..3).map(|l| hp[(row, 3 * l + kk)] * gn[b][l]).sum::<f64>();
                    }
                }
            }
            for a in 0..8 {
                for i in 0..3 {
                    for col in 0..24 {
                        let v: f64 = (0..3).map(|j| gn[a][j] * t[(3 * j + i, col)]).sum();
                        k[(3 * a + i, col)] += wg * v;
                    }
                }
            }
        }
    }
    ElementState { energy, force, tangent: k, min_j }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fem::hex8::unit_stiffness;

    fn sample_f() -> Matrix3<f64> {
        Matrix3::new(1.1, 0.2, -0.1, 0.05, 0.9, 0.3, -0.2, 0.1, 1.2)
    }

    #[test]
    fn stress_and_hessian_are_derivatives() {
        let law = NeoHookean::from_lame(3.0, 1.5);
        let f = sample_f();
        let p = law.pk1(&f);
        let h = law.hessian(&f);
        let eps = 1e-6;
        for k in 0..9 {
            let mut fp = f;
            let mut fm = f;
            fp[k] += eps;
            fm[k] -= eps;
            let dp = (law.energy_density(&fp) - law.energy_density(&fm)) / (2.0 * eps);
            assert!((dp - p[k]).abs() < 1e-7, "P[{k}]");
            let dh = (law.pk1(&fp) - law.pk1(&fm)) / (2.0 * eps);
            for q in 0..9 {
                assert!((dh[q] - h[(q, k)]).abs() < 1e-6, "H[{q},{k}]");
            }
        }
    }

    #[test]
    fn rest_tangent_is_the_linear_stiffness_and_rest_is_stress_free() {
        let (lambda, mu) = (2.0, 0.7);
        let law = NeoHookean::from_lame(lambda, mu);
        let g = gauss_gradients(1.0);
        let s = element(&law, &g, &[0.0; 24], 1.0, 1.0, true, true);
        assert!(s.force.iter().all(|v| v.abs() < 1e-15));
        let k = s.tangent.unwrap();
        assert!((*k - unit_stiffness(lambda, mu)).norm() < 1e-12);
    }

    #[test]
    fn inverted_element_is_finite() {
        let law = NeoHookean::from_lame(2.0, 0.7);
        let g = gauss_gradients(0.1);
        let mut u = [0.0; 24];
        for a in 0..8 {
            if (a >> 2) & 1 == 1 {
                u[3 * a + 2] = -0.25; // the top face pushed through the bottom
            }
        }
        let s = element(&law, &g, &u, 0.1, 1.0, true, true);
        assert!(s.min_j < 0.0);
        assert!(s.energy.is_finite() && s.force.iter().all(|v| v.is_finite()));
        let k = s.tangent.unwrap();
        assert!(k.iter().all(|v| v.is_finite()));
        assert!(k.symmetric_eigenvalues().iter().all(|&l| l > -1e-9));
    }
}
