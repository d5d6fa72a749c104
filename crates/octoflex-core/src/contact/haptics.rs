//! The force a haptic device feels between two finite element steps (after Courtecuisse
//! et al. 2014): the last step's contact points keep their compliance
//! `W = h² Nᵀ H A⁻¹ Hᵀ N` (one column per point from the body's own CG on the step's
//! operator `A`, `N` the normals), and a new tool translation `δ` from the last step's pose
//! changes the free gaps to `g_free(δ) = g* − W λ* − Nᵀ δ` (`λ*`, `g*` the last step's
//! normal forces and gaps). The forces then solve the small complementarity problem
//!
//! ```text
//! 0 ≤ λ ⊥ g_free(δ) + W λ ≥ 0
//! ```
//!
//! by projected Gauss–Seidel from `λ*`, and the tool feels `−Σ λ_p n_p`. At `δ = 0` this
//! gives back the step's force. The model is plain data ([`Send`]): the step thread hands a
//! new one to the device thread after each step, which calls [`HapticModel::force`] at its
//! own rate (frictionless, the points of the last step only: a tool moving onto new surface
//! feels the new points at the next step).

/// The contact compliance of one obstacle's points after a step.
#[derive(Debug, Clone, PartialEq)]
pub struct HapticModel {
    /// The tool's reference point at the step's end (m).
    pub position: [f64; 3],
    pub normals: Vec<[f64; 3]>,
    /// Normal forces `λ*` (N).
    pub forces: Vec<f64>,
    /// Gaps `g*` (m).
    pub gaps: Vec<f64>,
    /// `W` (m/N), row-major `m × m`.
    pub compliance: Vec<f64>,
    /// `g* − W λ*`.
    free: Vec<f64>,
}

/// Gauss–Seidel sweeps at most, and the relative change of `λ` that stops them.
const SWEEPS: usize = 200;
const STOP: f64 = 1e-6;

impl HapticModel {
    pub fn new(position: [f64; 3], normals: Vec<[f64; 3]>, forces: Vec<f64>, gaps: Vec<f64>, compliance: Vec<f64>) -> Self {
        let m = forces.len();
        // W is symmetric up to the CG tolerance of its columns: use its symmetric part.
        let mut w = compliance;
        for i in 0..m {
            for j in 0..i {
                let s = 0.5 * (w[i * m + j] + w[j * m + i]);
                w[i * m + j] = s;
                w[j * m + i] = s;
            }
        }
        let free = (0..m).map(|i| gaps[i] - (0..m).map(|j| w[i * m + j] * forces[j]).sum::<f64>()).collect();
        Self { position, normals, forces, gaps, compliance: w, free }
    }

    pub fn points(&self) -> usize {
        self.forces.len()
    }

    /// The normal forces for the tool's reference point at `position`.
    pub fn solve(&self, position: [f64; 3]) -> Vec<f64> {
        let m = self.points();
        let d: [f64; 3] = std::array::from_fn(|c| position[c] - self.position[c]);
        let g: Vec<f64> = (0..m).map(|i| self.free[i] - (self.normals[i][0] * d[0] + self.normals[i][1] * d[1] + self.normals[i][2] * d[2])).collect();
        let mut lambda = self.forces.clone();
        let w = &self.compliance;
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

    /// The force the tool feels at `position` (N): minus the obstacle's force on the body.
    pub fn force(&self, position: [f64; 3]) -> [f64; 3] {
        let l = self.solve(position);
        let mut f = [0.0; 3];
        for (li, n) in l.iter().zip(&self.normals) {
            for c in 0..3 {
                f[c] -= li * n[c];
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
}
