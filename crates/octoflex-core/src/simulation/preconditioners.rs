//! The bases as preconditioners of CG in the nodal space.
//!
//! CG on the hierarchical system `K_h = Sᵀ K S` from zero produces exactly the iterates
//! `x_k = S y_k` of CG on `K` preconditioned by `S Sᵀ`; with fixed coefficients dropped
//! (mask `D`), the preconditioner is `Π S D Sᵀ Π`. We run the latter: one code path for
//! constraints, springs and dynamics, and the nodal residual is available every iteration.

use crate::hierarchy::Hierarchy;
use crate::solver::cg::Preconditioner;

/// Which basis (preconditioner) CG uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Basis {
    /// Classical nodal basis: plain CG.
    Nodal,
    /// Nodal basis with 3×3 block-Jacobi scaling.
    Jacobi,
    /// The paper's hierarchical basis (`S Sᵀ`).
    Hierarchical,
    /// BPX: the multilevel generating system with block-diagonal scaling.
    Bpx,
    /// Geometric multigrid V-cycle (Galerkin coarse operators, Chebyshev smoother).
    Multigrid,
}

impl Basis {
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "nodal" => Some(Self::Nodal),
            "jacobi" => Some(Self::Jacobi),
            "hierarchical" => Some(Self::Hierarchical),
            "bpx" => Some(Self::Bpx),
            "multigrid" => Some(Self::Multigrid),
            _ => None,
        }
    }

    pub fn name(&self) -> &'static str {
        match self {
            Self::Nodal => "nodal",
            Self::Jacobi => "jacobi",
            Self::Hierarchical => "hierarchical",
            Self::Bpx => "bpx",
            Self::Multigrid => "multigrid",
        }
    }

    pub const NAMES: &'static [&'static str] = &["nodal", "jacobi", "hierarchical", "bpx", "multigrid"];
}

/// `z = S D Sᵀ r` with `D` zero on dropped coefficients.
pub struct HierarchicalPreconditioner<'a> {
    pub hierarchy: &'a Hierarchy,
    pub dropped: &'a [bool],
    pub coef: Vec<f64>,
    pub scratch: Vec<Vec<f64>>,
}

impl<'a> HierarchicalPreconditioner<'a> {
    pub fn new(hierarchy: &'a Hierarchy, dropped: &'a [bool]) -> Self {
        Self { hierarchy, dropped, coef: vec![0.0; 3 * hierarchy.n_coefficients], scratch: hierarchy.scratch() }
    }
}

impl Preconditioner for HierarchicalPreconditioner<'_> {
    fn apply(&mut self, r: &[f64], z: &mut [f64]) {
        self.hierarchy.apply_st(r, &mut self.coef, &mut self.scratch);
        for (c, &d) in self.coef.iter_mut().zip(self.dropped) {
            if d {
                *c = 0.0;
            }
        }
        self.hierarchy.apply_s(&self.coef, z, &mut self.scratch);
    }
}

/// Block-Jacobi: inverse 3×3 diagonal blocks.
pub struct BlockJacobi {
    pub inv: Vec<[f64; 9]>,
}

impl BlockJacobi {
    pub fn new(diag: &[[f64; 9]]) -> Self {
        let inv = diag
            .iter()
            .map(|d| {
                let m = nalgebra::Matrix3::from_row_slice(d);
                match m.try_inverse() {
                    Some(i) => {
                        let mut o = [0.0; 9];
                        for p in 0..3 {
                            for q in 0..3 {
                                o[3 * p + q] = i[(p, q)];
                            }
                        }
                        o
                    }
                    None => [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                }
            })
            .collect();
        Self { inv }
    }
}

impl Preconditioner for BlockJacobi {
    fn apply(&mut self, r: &[f64], z: &mut [f64]) {
        for (i, b) in self.inv.iter().enumerate() {
            let (x0, x1, x2) = (r[3 * i], r[3 * i + 1], r[3 * i + 2]);
            z[3 * i] = b[0] * x0 + b[1] * x1 + b[2] * x2;
            z[3 * i + 1] = b[3] * x0 + b[4] * x1 + b[5] * x2;
            z[3 * i + 2] = b[6] * x0 + b[7] * x1 + b[8] * x2;
        }
    }
}
