//! External loads: gravity, point forces and springs to moving targets.
//!
//! Gravity: `f_i = m_i g` with `m_i = ∫ N_i ρ dV` the mass a DOF node carries (on the
//! uniform level `Σ_c fill_c ρ h³ / 8` over its cells). A force `F` at a point loads the
//! DOF nodes of its tie with `w_i F`. A spring of stiffness `k` from a material point `p`
//! (rest position `X_p`) to a target `t` has energy `½ k |X_p + Σ_i w_i u_i − t|²`: a
//! constant force `k w_i (t − X_p)` and a stiffness `k w wᵀ ⊗ I₃` added to the operator.
//!
//! Every load remembers the fine cell it lies in (its *anchor*), so that it is tied again
//! when the mechanical leaves change.

use crate::discretization::{Discretization, Tie};
use crate::body::embedding::EmbeddedPoint;

/// Handle of a spring.
pub type SpringId = usize;

/// Where a load acts: a point in a fine cell with the cell's trilinear weights.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Anchor {
    pub fine_cell: u32,
    pub weights: [f64; 8],
}

impl Anchor {
    pub fn of(p: &EmbeddedPoint) -> Self {
        Self { fine_cell: p.cell, weights: p.weights }
    }

    pub fn tie(&self, disc: &Discretization) -> Tie {
        disc.tie_in_fine_cell(self.fine_cell, self.weights)
    }
}

/// A spring from a material point to a target.
#[derive(Debug, Clone)]
pub struct Spring {
    pub anchor: Anchor,
    /// The anchor's DOF nodes and weights on the current leaves.
    pub tie: Tie,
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
        let wx = self.tie.eval(x);
        self.tie.scatter_add(s * self.stiffness, wx, y);
    }

    /// Constant part of the force, `k w (t − X)`.
    pub fn add_constant_force(&self, f: &mut [f64]) {
        let d: [f64; 3] = std::array::from_fn(|c| self.target[c] - self.rest[c]);
        self.tie.scatter_add(self.stiffness, d, f);
    }

    /// Current anchor position for displacement `u`.
    pub fn anchor_position(&self, u: &[f64]) -> [f64; 3] {
        let d = self.tie.eval(u);
        std::array::from_fn(|c| self.rest[c] + d[c])
    }
}

/// Point load at an anchored point.
#[derive(Debug, Clone)]
pub struct PointLoad {
    pub anchor: Anchor,
    pub tie: Tie,
    pub force: [f64; 3],
}
