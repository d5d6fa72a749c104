//! Dirichlet constraints on DOF nodes, per axis, with prescribed displacements.
//!
//! In the nodal space they are enforced by projection in CG (any vertex set, any
//! preconditioner). The hierarchical basis additionally drops the coefficients of fixed
//! vertices; where the fixed set is closed under parents (a grid-aligned face of the root)
//! this *is* CG on the reduced hierarchical system, otherwise the projection keeps it exact.
//!
//! The rules that made the constraints are kept ([`FixRule`]): when the mechanical leaves
//! change, the constraints of the new DOF nodes are made again from them.

/// Per-DOF fixed flags and prescribed displacement values (3 per node).
#[derive(Debug, Clone)]
pub struct Constraints {
    pub fixed: Vec<bool>,
    pub prescribed: Vec<f64>,
}

impl Constraints {
    pub fn new(nodes: usize) -> Self {
        Self { fixed: vec![false; 3 * nodes], prescribed: vec![0.0; 3 * nodes] }
    }

    /// Fixes the selected axes of a node at displacement `value`.
    pub fn fix(&mut self, node: usize, axes: [bool; 3], value: [f64; 3]) {
        for c in 0..3 {
            if axes[c] {
                self.fixed[3 * node + c] = true;
                self.prescribed[3 * node + c] = value[c];
            }
        }
    }

    /// Releases every constraint.
    pub fn clear(&mut self) {
        self.fixed.iter_mut().for_each(|f| *f = false);
        self.prescribed.iter_mut().for_each(|p| *p = 0.0);
    }

    /// Number of fixed DOFs.
    pub fn count(&self) -> usize {
        self.fixed.iter().filter(|f| **f).count()
    }
}

/// How some DOF nodes were fixed (what a change of leaves applies again).
#[derive(Debug, Clone, PartialEq)]
pub enum FixRule {
    /// Every DOF node whose rest position lies in the closed box `[lo, hi]`.
    Box { lo: [f64; 3], hi: [f64; 3], axes: [bool; 3], value: [f64; 3] },
    /// The nodes at these fine-lattice keys (where they are DOF nodes).
    Keys { keys: Vec<u64>, axes: [bool; 3], value: [f64; 3] },
    /// The DOF nodes tied to these surface vertices.
    Surface { vertices: Vec<usize>, axes: [bool; 3] },
}
