//! External loads: gravity, point forces and springs to moving targets.
//!
//! Gravity: `f_a = Σ_c fill_c ρ h³ g / 8` over the cells of node `a` (`∫ N_a ρ g dV`).
//! A force `F` at an embedded point loads its cell's nodes with `w_a F`.
//! A spring of stiffness `k` from an embedded point `p` (rest position `X_p`) to a target
//! `t` has energy `½ k |X_p + Σ_a w_a u_a − t|²`: a constant force `k w_a (t − X_p)` and a
//! stiffness `k w wᵀ ⊗ I₃` added to the operator.

use crate::geometry::embedding::EmbeddedPoint;

/// Handle of a spring.
pub type SpringId = usize;

/// A spring from a material point to a target.
#[derive(Debug, Clone, Copy)]
pub struct Spring {
    /// Node indices and trilinear weights of the anchor.
    pub nodes: [u32; 8],
    pub weights: [f64; 8],
    /// Rest position of the anchor (m).
    pub rest: [f64; 3],
    /// Target position (m).
    pub target: [f64; 3],
    /// Stiffness (N/m).
    pub stiffness: f64,
}

impl Spring {
    /// `y += s k w (wᵀ x)` per component.
    pub fn apply_add(&self, s: f64, x: &[f64], y: &mut [f64]) {
        let mut wx = [0.0; 3];
        for a in 0..8 {
            let n = 3 * self.nodes[a] as usize;
            for c in 0..3 {
                wx[c] += self.weights[a] * x[n + c];
            }
        }
        for a in 0..8 {
            let n = 3 * self.nodes[a] as usize;
            for c in 0..3 {
                y[n + c] += s * self.stiffness * self.weights[a] * wx[c];
            }
        }
    }

    /// Constant part of the force, `k w (t − X)`.
    pub fn add_constant_force(&self, f: &mut [f64]) {
        for a in 0..8 {
            let n = 3 * self.nodes[a] as usize;
            for c in 0..3 {
                f[n + c] += self.stiffness * self.weights[a] * (self.target[c] - self.rest[c]);
            }
        }
    }

    /// Current anchor position for displacement `u`.
    pub fn anchor(&self, u: &[f64]) -> [f64; 3] {
        let mut p = self.rest;
        for a in 0..8 {
            let n = 3 * self.nodes[a] as usize;
            for c in 0..3 {
                p[c] += self.weights[a] * u[n + c];
            }
        }
        p
    }
}

/// Point load at an embedded point.
#[derive(Debug, Clone, Copy)]
pub struct PointLoad {
    pub nodes: [u32; 8],
    pub weights: [f64; 8],
    pub force: [f64; 3],
}

/// Nodes and weights of an embedded point.
pub fn resolve(cells: &[[u32; 8]], p: &EmbeddedPoint) -> ([u32; 8], [f64; 8]) {
    (cells[p.cell as usize], p.weights)
}
