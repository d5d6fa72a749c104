//! Sparse direct Cholesky (faer) on the free DOFs: the reference solution.

use faer::linalg::solvers::Solve;
use faer::sparse::{SparseColMat, Triplet};
use faer::Side;
use thiserror::Error;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum DirectError {
    #[error("the system matrix is not positive definite on the free DOFs (is the body fixed? a static solve needs fixed points or springs to remove the 6 rigid motions): {0}")]
    NotPositiveDefinite(String),
    #[error("building the sparse matrix failed: {0}")]
    Build(String),
}

/// faer's sparse Cholesky splits its work by the size of the rayon pool, which changes the
/// rounding with the thread count; sequential, the factor and the solves are the same bits
/// with any number of threads (the direct solves are the reference and the multigrid's
/// coarsest level, small next to the matrix-free fine level).
fn sequential() {
    faer::set_global_parallelism(faer::Par::Seq);
}

/// A factorized system restricted to the free DOFs.
pub struct DirectSolver {
    free: Vec<usize>,
    llt: faer::sparse::linalg::solvers::Llt<usize, f64>,
}

impl DirectSolver {
    /// `triplets` are `(row, col, value)` of the full matrix (duplicates summed); DOFs
    /// where `fixed[i]` are removed.
    pub fn new(n: usize, triplets: &[(usize, usize, f64)], fixed: &[bool]) -> Result<Self, DirectError> {
        sequential();
        let mut map = vec![usize::MAX; n];
        let mut free = Vec::new();
        for i in 0..n {
            if !fixed[i] {
                map[i] = free.len();
                free.push(i);
            }
        }
        let t: Vec<Triplet<usize, usize, f64>> = triplets
            .iter()
            .filter(|&&(r, c, _)| map[r] != usize::MAX && map[c] != usize::MAX && map[r] >= map[c])
            .map(|&(r, c, v)| Triplet::new(map[r], map[c], v))
            .collect();
        let nf = free.len();
        let a = SparseColMat::<usize, f64>::try_new_from_triplets(nf, nf, &t).map_err(|e| DirectError::Build(format!("{e:?}")))?;
        let llt = a.sp_cholesky(Side::Lower).map_err(|e| DirectError::NotPositiveDefinite(format!("{e:?}")))?;
        Ok(Self { free, llt })
    }

    /// Solves for the free DOFs of `x` given `b` and the prescribed values already in `x`;
    /// `apply(x, y)` is `y = A x` (used to move prescribed values to the right side).
    pub fn solve(&self, apply: &mut dyn FnMut(&[f64], &mut [f64]), b: &[f64], x: &mut [f64], fixed: &[bool]) {
        let n = b.len();
        let mut xd = vec![0.0; n];
        for i in 0..n {
            if fixed[i] {
                xd[i] = x[i];
            }
        }
        let mut ax = vec![0.0; n];
        apply(&xd, &mut ax);
        let mut rhs = faer::Mat::<f64>::from_fn(self.free.len(), 1, |i, _| b[self.free[i]] - ax[self.free[i]]);
        sequential();
        self.llt.solve_in_place(rhs.as_mut());
        for (i, &f) in self.free.iter().enumerate() {
            x[f] = rhs[(i, 0)];
        }
    }
}
