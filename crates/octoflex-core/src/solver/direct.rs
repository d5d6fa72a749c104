//! Sparse direct Cholesky (faer) on the free DOFs: the reference solution.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::sparse::linalg::cholesky::{factorize_symbolic_cholesky, CholeskySymbolicParams, LltRef, SymbolicCholesky};
use faer::sparse::linalg::SupernodalThreshold;
use faer::sparse::{Argsort, Pair, SparseColMat, SparseColMatRef, SymbolicSparseColMat};
use faer::{Conj, Par, Side};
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
    /// The symbolic factor (ordering, elimination tree, supernodes) and the values of `L`.
    symbolic: SymbolicCholesky<usize>,
    l_values: Vec<f64>,
    /// What [`refactor`](Self::refactor) reuses besides the symbolic factor: the matrix
    /// pattern, the order of its values, which input triplets it holds, and the storage of
    /// a factorisation (a second `L` and the workspace, so a failed refactorisation leaves
    /// the previous factor in place).
    pattern: SymbolicSparseColMat<usize>,
    order: Argsort<usize>,
    kept: Vec<u32>,
    n_triplets: usize,
    spare: Vec<f64>,
    workspace: MemBuffer,
    /// Where no two triplets share an entry (no duplicates to sum): the triplet whose value
    /// each stored entry of the pattern takes, in the pattern's (column-major) order, and
    /// the storage those values are gathered into. A refactorisation then neither copies
    /// the pattern nor allocates.
    entry_triplet: Option<Vec<u32>>,
    entry_values: Vec<f64>,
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
        let kept: Vec<u32> = (0..triplets.len())
            .filter(|&k| {
                let (r, c, _) = triplets[k];
                map[r] != usize::MAX && map[c] != usize::MAX && map[r] >= map[c]
            })
            .map(|k| k as u32)
            .collect();
        let idx: Vec<Pair<usize, usize>> = kept.iter().map(|&k| Pair::new(map[triplets[k as usize].0], map[triplets[k as usize].1])).collect();
        let nf = free.len();
        let (pattern, order) = SymbolicSparseColMat::try_new_from_indices(nf, nf, &idx).map_err(|e| DirectError::Build(format!("{e:?}")))?;
        // AMD ordering, and always the supernodal factorisation: faer's automatic choice
        // (a flop-ratio heuristic) took the simplicial one for small coarsest levels,
        // where it refactorised slower than the supernodal one.
        let params = CholeskySymbolicParams { supernodal_flop_ratio_threshold: SupernodalThreshold::FORCE_SUPERNODAL, ..Default::default() };
        let symbolic = factorize_symbolic_cholesky(pattern.as_ref(), Side::Lower, Default::default(), params).map_err(|e| DirectError::Build(format!("{e:?}")))?;
        let workspace = MemBuffer::try_new(symbolic.factorize_numeric_llt_scratch::<f64>(Par::Seq, Default::default())).map_err(|e| DirectError::Build(format!("{e:?}")))?;
        let len = symbolic.len_val();
        // Each entry's source triplet, read off a matrix whose values are the triplet
        // numbers (exact integers: nothing is summed when the pattern has an entry per
        // triplet).
        let entry_triplet = (pattern.compute_nnz() == kept.len())
            .then(|| SparseColMat::<usize, f64>::new_from_argsort(pattern.clone(), &order, &kept.iter().map(|&k| k as f64).collect::<Vec<_>>()))
            .and_then(Result::ok)
            .map(|m| m.val().iter().map(|&v| v as u32).collect::<Vec<u32>>());
        let entry_values = vec![0.0; entry_triplet.as_ref().map_or(0, Vec::len)];
        let mut this = Self { free, symbolic, l_values: vec![0.0; len], pattern, order, kept, n_triplets: triplets.len(), spare: vec![0.0; len], workspace, entry_triplet, entry_values };
        this.refactor_values(|k| triplets[k].2)?;
        Ok(this)
    }

    /// Factorises new values in the pattern of the construction: `triplets` must list the
    /// same `(row, col)` in the same order (e.g. the same block-sparse matrix's triplets),
    /// only the values differ. Skips the symbolic analysis (ordering, elimination tree),
    /// most of the cost of [`new`](Self::new) on small systems. On failure the previous
    /// factor is kept.
    pub fn refactor(&mut self, triplets: &[(usize, usize, f64)]) -> Result<(), DirectError> {
        if triplets.len() != self.n_triplets {
            return Err(DirectError::Build(format!("refactor needs the {} triplets of the construction, got {}", self.n_triplets, triplets.len())));
        }
        self.refactor_values(|k| triplets[k].2)
    }

    /// [`refactor`](Self::refactor) with `value(k)` the new value of triplet `k` of the
    /// construction, without building the triplets (the pattern is the construction's).
    pub fn refactor_values(&mut self, value: impl Fn(usize) -> f64) -> Result<(), DirectError> {
        sequential();
        let owned;
        let a = match &self.entry_triplet {
            Some(source) => {
                for (v, &k) in self.entry_values.iter_mut().zip(source) {
                    *v = value(k as usize);
                }
                SparseColMatRef::new(self.pattern.as_ref(), &self.entry_values)
            }
            None => {
                let values: Vec<f64> = self.kept.iter().map(|&k| value(k as usize)).collect();
                owned = SparseColMat::<usize, f64>::new_from_argsort(self.pattern.clone(), &self.order, &values).map_err(|e| DirectError::Build(format!("{e:?}")))?;
                owned.as_ref()
            }
        };
        // faer's `Llt::try_new_with_symbolic` with its defaults (the same bits), into the
        // spare storage.
        self.symbolic
            .factorize_numeric_llt::<f64>(&mut self.spare, a, Side::Lower, Default::default(), Par::Seq, MemStack::new(&mut self.workspace), Default::default())
            .map_err(|e| DirectError::NotPositiveDefinite(format!("{e:?}")))?;
        std::mem::swap(&mut self.l_values, &mut self.spare);
        Ok(())
    }

    /// Whether the factor is supernodal (always, see [`new`](Self::new)).
    pub fn is_supernodal(&self) -> bool {
        matches!(self.symbolic.raw(), faer::sparse::linalg::cholesky::SymbolicCholeskyRaw::Supernodal(_))
    }

    /// Bytes held: the factor's values (two copies: a failed refactorisation keeps the
    /// previous one), the matrix pattern, the value maps and the workspace (the symbolic
    /// factor's own index arrays are not counted).
    pub fn bytes(&self) -> usize {
        let pattern = 8 * (self.pattern.col_ptr().len() + self.pattern.row_idx().len());
        8 * (self.free.len() + self.l_values.len() + self.spare.len() + self.entry_values.len()) + 4 * (self.kept.len() + self.entry_triplet.as_ref().map_or(0, Vec::len)) + pattern + self.workspace.len()
    }

    /// Number of free DOFs (the factor's order).
    pub fn free_count(&self) -> usize {
        self.free.len()
    }

    /// Whether a refactorisation gathers the new values straight into the pattern (no
    /// duplicate triplets to sum): neither a copy of the pattern nor an allocation.
    pub fn refactors_in_place(&self) -> bool {
        self.entry_triplet.is_some()
    }

    /// `x = A⁻¹ b` on the free DOFs (the others of `x` set to zero): [`solve`](Self::solve)
    /// with every prescribed value zero, without applying `A` to move them to the right side.
    pub fn solve_homogeneous(&self, b: &[f64], x: &mut [f64]) {
        x.iter_mut().for_each(|v| *v = 0.0);
        self.solve_free(|i| b[i], x);
    }

    /// `x[free] = A⁻¹ rhs[free]`, `rhs(i)` the right-hand side at DOF `i`.
    fn solve_free(&self, rhs: impl Fn(usize) -> f64, x: &mut [f64]) {
        let mut m = faer::Mat::<f64>::from_fn(self.free.len(), 1, |i, _| rhs(self.free[i]));
        sequential();
        let mut scratch = MemBuffer::new(self.symbolic.solve_in_place_scratch::<f64>(1, Par::Seq));
        LltRef::<'_, usize, f64>::new(&self.symbolic, &self.l_values).solve_in_place_with_conj(Conj::No, m.as_mut(), Par::Seq, MemStack::new(&mut scratch));
        for (i, &f) in self.free.iter().enumerate() {
            x[f] = m[(i, 0)];
        }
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
        self.solve_free(|i| b[i] - ax[i], x);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Triplets of `d I + tridiag(−1, ·, −1)` on `n` DOFs, plus a far coupling, scaled.
    fn triplets(n: usize, d: f64, scale: f64) -> Vec<(usize, usize, f64)> {
        let mut t = Vec::new();
        for i in 0..n {
            t.push((i, i, scale * d));
            if i + 1 < n {
                t.push((i, i + 1, -scale));
                t.push((i + 1, i, -scale));
            }
        }
        t.push((0, n - 1, -0.5 * scale));
        t.push((n - 1, 0, -0.5 * scale));
        t
    }

    fn solve(s: &DirectSolver, n: usize) -> Vec<f64> {
        let b: Vec<f64> = (0..n).map(|i| ((i as f64) * 0.7).sin()).collect();
        let mut x = vec![0.0; n];
        s.solve_homogeneous(&b, &mut x);
        x
    }

    /// New values refactorised in the reused storage give the bits of a factor built from
    /// scratch; values that are not positive definite are refused and leave the previous
    /// factor in place.
    #[test]
    fn refactor_values_gives_the_bits_of_a_new_factor_and_keeps_it_on_failure() {
        let n = 40;
        let fixed = vec![false; n];
        let first = triplets(n, 3.0, 1.0);
        let second = triplets(n, 2.5, 1.7);
        let mut s = DirectSolver::new(n, &first, &fixed).unwrap();
        let x1 = solve(&s, n);
        s.refactor_values(|k| second[k].2).unwrap();
        let fresh = DirectSolver::new(n, &second, &fixed).unwrap();
        let (x2, want) = (solve(&s, n), solve(&fresh, n));
        assert!(x2.iter().zip(&want).all(|(a, b)| a.to_bits() == b.to_bits()));
        assert!(x2.iter().zip(&x1).any(|(a, b)| a != b));
        let indefinite = triplets(n, -3.0, 1.0);
        assert!(matches!(s.refactor_values(|k| indefinite[k].2), Err(DirectError::NotPositiveDefinite(_))));
        let kept = solve(&s, n);
        assert!(kept.iter().zip(&want).all(|(a, b)| a.to_bits() == b.to_bits()), "the previous factor stays");
    }

    /// Triplets that share entries (summed, e.g. a diagonal shift listed apart) take faer's
    /// summing path; without duplicates the values are placed straight into the pattern.
    /// Both refactorise to the bits of a new factor.
    #[test]
    fn refactor_with_and_without_duplicate_triplets_gives_the_bits_of_a_new_factor() {
        let n = 30;
        let fixed = vec![false; n];
        let shifted = |d: f64, scale: f64| {
            let mut t = triplets(n, d, scale);
            t.extend((0..n).map(|i| (i, i, 0.25 * scale)));
            t
        };
        for (first, second) in [(triplets(n, 3.0, 1.0), triplets(n, 2.5, 1.7)), (shifted(3.0, 1.0), shifted(2.5, 1.7))] {
            let mut s = DirectSolver::new(n, &first, &fixed).unwrap();
            assert_eq!(s.entry_triplet.is_some(), first.len() == triplets(n, 3.0, 1.0).len());
            s.refactor(&second).unwrap();
            let fresh = DirectSolver::new(n, &second, &fixed).unwrap();
            let (got, want) = (solve(&s, n), solve(&fresh, n));
            assert!(got.iter().zip(&want).all(|(a, b)| a.to_bits() == b.to_bits()));
        }
    }
}
