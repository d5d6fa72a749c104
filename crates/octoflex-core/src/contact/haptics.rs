//! The force a haptic device feels between two finite element steps (after Courtecuisse
//! et al. 2014): the last step's contact points and the tool's grasped points keep their
//! compliance, and a new tool translation `δ` from the last step's pose gives the forces of
//! a small constraint problem on it.
//!
//! The rows are the `m` contact points' normals and, when the tool holds a grasp, three
//! world-axis rows per grasped point (`3k` rows): `J = [Nᵀ H; H_b]`. Their compliance is
//! `W = h² J A⁻¹ Jᵀ` (one column per row from the body's own CG on the step's operator
//! `A`), and a translation `δ` changes the free gaps to `a − D δ`, with `a = g* − W λ*`
//! (`λ*` the last step's normal forces and grasp multipliers, `g*` its contact gaps and 0
//! on the grasp rows) and `D = [N; B]`, `B` the `k` stacked 3×3 identities (a grasped
//! point's target moves with the tool). The forces solve
//!
//! ```text
//! 0 ≤ λ_n ⊥ g_n = a_n − N δ + W_nn λ_n + W_nb λ_b ≥ 0      (contact: unilateral)
//!           g_b = a_b − B δ + W_bn λ_n + W_bb λ_b = 0      (grasp: equality, no projection)
//! ```
//!
//! The grasp rows ask for no change of the step's residual `e_p − target_p` rather than
//! for a zero one: the step holds the grasp to its tolerance only, and in the directions
//! where the grasped patch is stiff such a residual carries much force (asking for zero
//! moved the force at `δ = 0` by 20 % on a ball held by 121 points).
//!
//! The equality rows are eliminated once, when the model is built: with `P = W_bb⁺` (the
//! pseudo-inverse: where a cell holds more grasped points than its nodes have DOFs, `W_bb`
//! is singular and the split of the force among those points is not unique, their sum is),
//! `λ_b = −P (a_b − B δ + W_bn λ_n)` and the contact rows see the Schur complement
//!
//! ```text
//! 0 ≤ λ_n ⊥ ã − D̃ δ + S λ_n ≥ 0,   S = W_nn − W_nb P W_bn,  ã = a_n − W_nb P a_b,  D̃ = N − W_nb P B
//! ```
//!
//! solved by projected Gauss–Seidel from `λ_n*`; the tool feels
//! `−Σ λ_n n − Σ λ_b`, with `Σ λ_b = Bᵀλ_b` affine in `δ` and `λ_n` (precomputed). So a held
//! grasp costs the device loop nothing beyond the contact rows. At `δ = 0` this gives back
//! the step's force up to the step's own tolerances. The model is plain data ([`Send`]):
//! the step thread hands a new one to the device thread after each step, which calls
//! [`HapticModel::force`] at its own rate (frictionless, translations only, the points of
//! the last step only: a tool moving onto new surface feels the new points at the next step).

use nalgebra::{DMatrix, SymmetricEigen};

/// What a model is built from (and what a state file keeps of it).
#[derive(Debug, Clone, PartialEq)]
pub struct HapticParts {
    /// The tool's reference point at the step's end (m).
    pub position: [f64; 3],
    /// Contact normals (unit, world).
    pub normals: Vec<[f64; 3]>,
    /// Normal forces `λ_n*` (N).
    pub forces: Vec<f64>,
    /// Gaps `g_n*` (m).
    pub gaps: Vec<f64>,
    /// `W` (m/N), row-major `(m + 3k)²`: the contact rows, then per grasped point its x, y, z rows.
    pub compliance: Vec<f64>,
    /// The grasped points' multipliers `λ_b*` (N, world: the tool's force on each point).
    pub grasp_forces: Vec<[f64; 3]>,
}

/// The compliance of one obstacle's contact and grasped points after a step.
#[derive(Debug, Clone, PartialEq)]
pub struct HapticModel {
    /// The tool's reference point at the step's end (m).
    pub position: [f64; 3],
    pub normals: Vec<[f64; 3]>,
    /// Normal forces `λ*` (N).
    pub forces: Vec<f64>,
    /// Gaps `g*` (m).
    pub gaps: Vec<f64>,
    /// `W` (m/N), row-major `(m + 3k)²` (symmetrised).
    pub compliance: Vec<f64>,
    /// The grasped points' multipliers (N), as in [`HapticParts`].
    pub grasp_forces: Vec<[f64; 3]>,
    /// `S` (m/N, `m × m`).
    schur: Vec<f64>,
    /// `ã` (m).
    free: Vec<f64>,
    /// Rows of `D̃`.
    slope: Vec<[f64; 3]>,
    /// `Σ λ_b = grasp0 + grasp_slope δ − Σ_j grasp_coupling_j λ_{n,j}`.
    grasp0: [f64; 3],
    grasp_slope: [f64; 9],
    grasp_coupling: Vec<[f64; 3]>,
}

/// Gauss–Seidel sweeps at most, and the relative change of `λ` that stops them.
const SWEEPS: usize = 200;
const STOP: f64 = 1e-6;
/// Eigenvalues of `W_bb` below this fraction of the largest count as zero in `P`. Every
/// column of `W` is `H` times a vector, so the null directions of a singular `W_bb` (more
/// grasped points than DOFs in a cell) come out at round-off (about 1e-16 of the largest);
/// the smallest physical ones were above 1e-7 on the balls of `tests/haptics.rs`.
const PINV_CUTOFF: f64 = 1e-8;

impl HapticModel {
    /// A model of contact rows only (no grasp).
    pub fn new(position: [f64; 3], normals: Vec<[f64; 3]>, forces: Vec<f64>, gaps: Vec<f64>, compliance: Vec<f64>) -> Self {
        Self::from_parts(HapticParts { position, normals, forces, gaps, compliance, grasp_forces: Vec::new() })
    }

    /// Builds the model: symmetrises `W` and eliminates the grasp rows (see the module docs).
    pub fn from_parts(p: HapticParts) -> Self {
        let m = p.forces.len();
        let k = 3 * p.grasp_forces.len();
        let n = m + k;
        assert_eq!(p.compliance.len(), n * n, "compliance of (contact + 3 x grasped) rows squared");
        // W is symmetric up to the CG tolerance of its columns: use its symmetric part.
        let mut w = p.compliance;
        for i in 0..n {
            for j in 0..i {
                let s = 0.5 * (w[i * n + j] + w[j * n + i]);
                w[i * n + j] = s;
                w[j * n + i] = s;
            }
        }
        // λ*, g* over all rows, and a = g* − W λ*; the grasp rows' g* is 0: they keep the
        // step's residual (see the module docs).
        let lambda: Vec<f64> = p.forces.iter().copied().chain(p.grasp_forces.iter().flatten().copied()).collect();
        let gap: Vec<f64> = p.gaps.iter().copied().chain(std::iter::repeat_n(0.0, k)).collect();
        let a: Vec<f64> = (0..n).map(|i| gap[i] - (0..n).map(|j| w[i * n + j] * lambda[j]).sum::<f64>()).collect();
        let mut schur: Vec<f64> = (0..m).flat_map(|i| (0..m).map(move |j| (i, j))).map(|(i, j)| w[i * n + j]).collect();
        let mut free = a[..m].to_vec();
        let mut slope = p.normals.clone();
        let (mut grasp0, mut grasp_slope, mut grasp_coupling) = ([0.0; 3], [0.0; 9], vec![[0.0; 3]; m]);
        if k > 0 {
            let wbb = DMatrix::from_fn(k, k, |i, j| w[(m + i) * n + m + j]);
            let eig = SymmetricEigen::new(wbb);
            let top = eig.eigenvalues.iter().fold(0.0f64, |t, &x| t.max(x));
            let inv = eig.eigenvalues.map(|x| if x > PINV_CUTOFF * top { 1.0 / x } else { 0.0 });
            let pinv = &eig.eigenvectors * DMatrix::from_diagonal(&inv) * eig.eigenvectors.transpose();
            // The right-hand sides P is applied to: a_b, the three columns of B, W_bn.
            let mut rhs = DMatrix::zeros(k, 4 + m);
            for i in 0..k {
                rhs[(i, 0)] = a[m + i];
                rhs[(i, 1 + i % 3)] = 1.0;
                for j in 0..m {
                    rhs[(i, 4 + j)] = w[(m + i) * n + j];
                }
            }
            let z = pinv * rhs;
            // Bᵀ Z: the sums over the grasped points, per axis.
            let sum = |col: usize| -> [f64; 3] {
                let mut s = [0.0; 3];
                for i in 0..k {
                    s[i % 3] += z[(i, col)];
                }
                s
            };
            grasp0 = sum(0).map(|x| -x);
            for c in 0..3 {
                let s = sum(1 + c);
                for r in 0..3 {
                    grasp_slope[3 * r + c] = s[r];
                }
            }
            for (j, g) in grasp_coupling.iter_mut().enumerate() {
                *g = sum(4 + j);
            }
            // W_nb Z: the contact rows' view of the eliminated grasp.
            for i in 0..m {
                let wz = |col: usize| (0..k).map(|q| w[i * n + m + q] * z[(q, col)]).sum::<f64>();
                free[i] -= wz(0);
                for c in 0..3 {
                    slope[i][c] -= wz(1 + c);
                }
                for j in 0..m {
                    schur[i * m + j] -= wz(4 + j);
                }
            }
            // The Schur complement of a symmetric matrix is symmetric: drop the round-off.
            for i in 0..m {
                for j in 0..i {
                    let s = 0.5 * (schur[i * m + j] + schur[j * m + i]);
                    schur[i * m + j] = s;
                    schur[j * m + i] = s;
                }
            }
        }
        Self { position: p.position, normals: p.normals, forces: p.forces, gaps: p.gaps, compliance: w, grasp_forces: p.grasp_forces, schur, free, slope, grasp0, grasp_slope, grasp_coupling }
    }

    /// What the model was built from.
    pub fn parts(&self) -> HapticParts {
        HapticParts {
            position: self.position,
            normals: self.normals.clone(),
            forces: self.forces.clone(),
            gaps: self.gaps.clone(),
            compliance: self.compliance.clone(),
            grasp_forces: self.grasp_forces.clone(),
        }
    }

    /// The same contact rows with the grasp's force frozen at the step's (the model before
    /// grasp rows existed; kept as the comparison that shows what they add).
    pub fn without_grasp(&self) -> Self {
        let m = self.points();
        let n = m + 3 * self.grasped();
        let mut model = Self::new(self.position, self.normals.clone(), self.forces.clone(), self.gaps.clone(), (0..m * m).map(|q| self.compliance[(q / m) * n + q % m]).collect());
        for l in &self.grasp_forces {
            for c in 0..3 {
                model.grasp0[c] += l[c];
            }
        }
        model
    }

    /// Contact points.
    pub fn points(&self) -> usize {
        self.forces.len()
    }

    /// Grasped points.
    pub fn grasped(&self) -> usize {
        self.grasp_forces.len()
    }

    /// The normal forces for the tool's reference point at `position`.
    pub fn solve(&self, position: [f64; 3]) -> Vec<f64> {
        let m = self.points();
        let d: [f64; 3] = std::array::from_fn(|c| position[c] - self.position[c]);
        let g: Vec<f64> = (0..m).map(|i| self.free[i] - (self.slope[i][0] * d[0] + self.slope[i][1] * d[1] + self.slope[i][2] * d[2])).collect();
        let mut lambda = self.forces.clone();
        let w = &self.schur;
        for _ in 0..SWEEPS {
            let mut change: f64 = 0.0;
            let mut size: f64 = 0.0;
            for i in 0..m {
                let wii = w[i * m + i];
                if !(wii > 0.0) {
                    continue;
                }
                let r = g[i] + (0..m).map(|j| w[i * m + j] * lambda[j]).sum::<f64>();
                let new = (lambda[i] - r / wii).max(0.0);
                change = change.max((new - lambda[i]).abs());
                size = size.max(new);
                lambda[i] = new;
            }
            if change <= STOP * size.max(f64::MIN_POSITIVE) {
                break;
            }
        }
        lambda
    }

    /// The force the tool feels at `position` (N): minus the obstacle's force on the body,
    /// its grasp's included.
    pub fn force(&self, position: [f64; 3]) -> [f64; 3] {
        let l = self.solve(position);
        let d: [f64; 3] = std::array::from_fn(|c| position[c] - self.position[c]);
        let mut f: [f64; 3] = std::array::from_fn(|r| -(self.grasp0[r] + (0..3).map(|c| self.grasp_slope[3 * r + c] * d[c]).sum::<f64>()));
        for ((li, n), t) in l.iter().zip(&self.normals).zip(&self.grasp_coupling) {
            for c in 0..3 {
                f[c] += -li * n[c] + li * t[c];
            }
        }
        f
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_point_is_a_spring_that_lets_go() {
        // One point of compliance 1e-3 m/N pushed down with 2 N at zero gap by a tool above
        // it (the obstacle's normal at the point points down, into the body).
        let m = HapticModel::new([0.0, 0.0, 1.0], vec![[0.0, 0.0, -1.0]], vec![2.0], vec![0.0], vec![1e-3]);
        let f = m.force([0.0, 0.0, 1.0]);
        assert!((f[2] - 2.0).abs() < 1e-12, "{f:?}");
        // 1 mm further down: 1 N more; 3 mm up: free.
        assert!((m.force([0.0, 0.0, 0.999])[2] - 3.0).abs() < 1e-9);
        assert_eq!(m.force([0.0, 0.0, 1.003])[2], 0.0);
    }

    #[test]
    fn a_grasped_point_pulls_both_ways_and_stiffens_the_contact() {
        // One grasped point of compliance 1e-3 m/N per axis holding 1 N up (the tool's
        // force on it): it is a spring in every direction, pushed or pulled.
        let c = |d: f64| vec![d, 0.0, 0.0, 0.0, d, 0.0, 0.0, 0.0, d];
        let parts = HapticParts { position: [0.0; 3], normals: vec![], forces: vec![], gaps: vec![], compliance: c(1e-3), grasp_forces: vec![[0.0, 0.0, 1.0]] };
        let m = HapticModel::from_parts(parts);
        let f = m.force([0.0; 3]);
        assert!((f[2] + 1.0).abs() < 1e-12 && f[0].abs() < 1e-12, "{f:?}");
        // 1 mm up: 1 N more pull on the tool; 2 mm sideways: 2 N back; 3 mm down: 2 N push.
        assert!((m.force([0.0, 0.0, 1e-3])[2] + 2.0).abs() < 1e-9);
        assert!((m.force([2e-3, 0.0, 0.0])[0] + 2.0).abs() < 1e-9);
        assert!((m.force([0.0, 0.0, -3e-3])[2] - 2.0).abs() < 1e-9);
        // Frozen (without the grasp rows) it feels the step's 1 N whatever the move.
        assert!((m.without_grasp().force([0.0, 0.0, 1e-3])[2] + 1.0).abs() < 1e-12);

        // A contact point coupled to the grasped point (W_nb ≠ 0): eliminating the grasp
        // must equal solving the full system. Contact row: normal −z, W_nn 2e-3, coupled
        // to the grasp's z row by 5e-4; the contact is pressed (force 1.5 N, gap 0).
        let w = vec![
            2e-3, 0.0, 0.0, 5e-4, //
            0.0, 1e-3, 0.0, 0.0, //
            0.0, 0.0, 1e-3, 0.0, //
            5e-4, 0.0, 0.0, 1e-3,
        ];
        let parts = HapticParts { position: [0.0; 3], normals: vec![[0.0, 0.0, -1.0]], forces: vec![1.5], gaps: vec![0.0], compliance: w.clone(), grasp_forces: vec![[0.0, 0.0, 0.5]] };
        let m = HapticModel::from_parts(parts);
        let d = -4e-4;
        // The full system at δ = (0, 0, d): a = g* − W λ* with λ* = (1.5, 0, 0, 0.5) and
        // D δ = (−d (the normal's z), 0, 0, d); g = a − Dδ + W λ = 0 on the active contact
        // and the grasp rows. A 2×2 solve on the coupled rows (contact, grasp z).
        let lam = [1.5, 0.0, 0.0, 0.5];
        let a: Vec<f64> = (0..4).map(|i| -(0..4).map(|j| w[i * 4 + j] * lam[j]).sum::<f64>()).collect();
        let (r0, r3) = (-(a[0] + d), -(a[3] - d));
        let det = w[0] * w[15] - w[3] * w[12];
        let (ln, lb) = ((r0 * w[15] - w[3] * r3) / det, (w[0] * r3 - w[12] * r0) / det);
        assert!(ln > 0.0);
        let f = m.force([0.0, 0.0, d]);
        assert!((f[2] - (ln - lb)).abs() < 1e-9 * (ln.abs() + lb.abs()), "{f:?} against {}", ln - lb);
        assert_eq!(m.solve([0.0, 0.0, d]).len(), 1);
    }
}
