//! Geometric multigrid on nested level spaces, and the BPX preconditioner.
//!
//! Levels are any [`Levels`]: the lattice levels of the octree [`Hierarchy`] (level `l`
//! has one 3-vector per vertex of an active level-`l` cell, `P_l` the trilinear
//! prolongation from level `l−1`), or the clamped leaf sets of an adaptive
//! discretization (the same V-cycle; only the transfers differ).
//! Coarse operators are Galerkin products `A_{l−1} = P̃_lᵀ A_l P̃_l` of the *assembled*
//! fine system (stiffness, mass, springs: whatever CG solves), where `P̃ = Π_l P_l Π_{l−1}`
//! masks constrained DOFs, so partially filled and fill-weighted coarse cells are exact
//! and Dirichlet conditions on any vertex set carry down. Fixed DOFs are decoupled
//! (identity-scaled rows) at every level.
//!
//! * [`Multigrid`]: a V-cycle with a Chebyshev–block-Jacobi smoother (the same polynomial
//!   before and after the coarse correction, so the cycle is symmetric positive
//!   definite), the coarsest level solved by sparse Cholesky (faer). Used as the CG
//!   preconditioner.
//! * [`Bpx`]: the multilevel generating system — every vertex of every active cell at
//!   every level — with diagonal scaling: `z = Σ_l Q_l D_l⁻¹ Q_lᵀ r`, `Q_l` the
//!   prolongation from level `l` to the finest, `D_l` the diagonal of `A_l`. O(N).

mod bpx;
mod coarse_rows;
mod corotated;
mod from_cells;
mod galerkin;
mod smoother;
#[cfg(test)]
mod tests;

use crate::assembly::{BlockSparseF32, BlockSparseMatrix};
use crate::hierarchy::Levels;
use crate::solver::cg::Preconditioner;
use crate::solver::direct::DirectSolver;
pub use bpx::Bpx;
pub use corotated::{CellBlocks, CorotatedLevels};
pub use from_cells::FineCells;
pub use galerkin::{galerkin_product, masked_block, masked_level_matrix};
pub use smoother::Chebyshev;
pub use coarse_rows::PointRow;

/// Parameters of the multigrid hierarchy.
#[derive(Debug, Clone, Copy)]
pub struct MultigridParams {
    /// Chebyshev degree of the pre- and post-smoother. Default 2.
    pub smoother_degree: usize,
    /// Lower end of the smoothing interval as a fraction of the estimated λ_max of
    /// `D⁻¹A`. Default 0.1.
    pub smoothing_range: f64,
    /// Use the deepest level with at most this many DOFs as the directly solved coarsest
    /// level. Default 1000.
    pub coarse_max_dofs: usize,
    /// Power iterations for λ_max. Default 12.
    pub power_iterations: usize,
    /// Apply the intermediate (coarse, not coarsest) levels in single precision. Default true.
    pub single_precision_coarse: bool,
    /// V-cycles that solve the first coarse level's correction: 1 (a plain V-cycle), 2
    /// (`e = V r + V (r − A V r)`, a W-cycle at that level only), or 0 (the default: 2 on
    /// the uniform level, 1 on adaptive leaves, where the second cycle saved no iteration
    /// on the pulled liver).
    /// The second cycle makes a CG iteration costlier (the first coarse level's assembled
    /// operator costs about as much to apply as the matrix-free finest one) but saves a CG
    /// iteration at the realtime tolerance, for the linear step and, with the history start
    /// ([`SolverParams::warm_start_history`](crate::SolverParams)), the corotational one:
    /// less time per step on the realtime liver. No effect where the first coarse level is
    /// the coarsest.
    pub first_coarse_cycles: usize,
    /// Corotational law, corotated levels ([`TangentPreconditioner::Corotated`](crate::TangentPreconditioner)):
    /// the nodes of the finest cells whose strain `‖Rᵀ F − I‖_F` at the centre exceeds
    /// this get one more smoothing step (block Jacobi on those nodes only) after the
    /// finest level's pre-smoother and before its post-smoother; the smoother's degree is
    /// `smoother_degree` there as on the coarse levels. Strongly strained cells near a load
    /// turn unlike their neighbours, which only the finest smoother sees; elsewhere the
    /// coarse levels follow the rotations. Default 0.7 (70 % stretch: on the realtime
    /// liver it selects a small share of the nodes and gives the step error of the extra
    /// degree everywhere; a lower threshold selects more nodes for no better error).
    /// Where no cell reaches it (a body at rest or mildly strained), the whole finest level
    /// gets one more Chebyshev degree instead, as before: there that is what saves a CG
    /// iteration (the realtime bench's beam). `f64::INFINITY`: no local step, always the
    /// extra degree everywhere (the former default, slower on the liver). 0: every free
    /// node.
    pub local_smoothing_strain: f64,
}

impl Default for MultigridParams {
    fn default() -> Self {
        Self { smoother_degree: 2, smoothing_range: 0.1, coarse_max_dofs: 1000, power_iterations: 12, single_precision_coarse: true, first_coarse_cycles: 0, local_smoothing_strain: 0.7 }
    }
}

/// One level: the operator with constrained DOFs decoupled, its mask and smoother.
pub struct Level {
    pub a: BlockSparseMatrix,
    pub fixed: Vec<bool>,
    pub smoother: Chebyshev,
    /// The masked operator's diagonal entry on each fixed DOF (`fixed_diag[k]` on DOF
    /// `fixed_idx[k]`): a fixed row of the operator is that entry alone.
    pub fixed_diag: Vec<f64>,
    /// The operator in single precision, applied by the smoother and the residual of the
    /// intermediate levels (half the memory traffic; the preconditioner stays symmetric).
    /// `None` on the finest level (applied exactly) and where disabled.
    pub a32: Option<BlockSparseF32>,
    /// Indices of the fixed DOFs.
    pub fixed_idx: Vec<u32>,
    /// The masked operator's 3×3 diagonal blocks.
    pub diag_blocks: Vec<[f64; 9]>,
}

impl Level {
    fn new(a: BlockSparseMatrix, fixed: Vec<bool>, params: &MultigridParams, fine: Option<OperatorFn<'_>>) -> Self {
        let blocks = a.diagonal_blocks(&[(1.0, &a.vals)]);
        Self::with_diagonal(a, blocks, fixed, params, fine)
    }

    /// A level with its masked diagonal blocks given (the finest level built from its
    /// cells has no assembled matrix: `a` is then an empty pattern of the level's size and
    /// `fine` must be given).
    fn with_diagonal(a: BlockSparseMatrix, blocks: Vec<[f64; 9]>, fixed: Vec<bool>, params: &MultigridParams, fine: Option<OperatorFn<'_>>) -> Self {
        let fixed_idx = crate::solver::vector::true_indices(&fixed);
        let fixed_diag: Vec<f64> = fixed_idx.iter().map(|&i| blocks[i as usize / 3][4 * (i as usize % 3)]).collect();
        let smoother = match fine {
            None => Chebyshev::from_diagonal(&blocks, params, &mut |p, q| a.apply(p, q)),
            Some(f) => {
                // The masked operator through `f`: q = A Π p, then q = diag p on fixed DOFs.
                let mut scratch = vec![0.0; 3 * blocks.len()];
                let mut apply = |p: &[f64], q: &mut [f64]| {
                    scratch.copy_from_slice(p);
                    for &i in &fixed_idx {
                        scratch[i as usize] = 0.0;
                    }
                    f(&scratch, q);
                    for (&i, &d) in fixed_idx.iter().zip(&fixed_diag) {
                        q[i as usize] = d * p[i as usize];
                    }
                };
                Chebyshev::from_diagonal(&blocks, params, &mut apply)
            }
        };
        Self { smoother, a, fixed, fixed_diag, a32: None, fixed_idx, diag_blocks: blocks }
    }
}

/// An operator `q = A p` given as a function, e.g. a matrix-free fine level.
pub type OperatorFn<'a> = &'a (dyn Fn(&[f64], &mut [f64]) + 'a);

/// One more smoothing step on some of the finest level's nodes, after its pre-smoother and
/// before its post-smoother (see [`MultigridParams::local_smoothing_strain`]).
#[derive(Clone, Copy)]
pub struct LocalSmoothing<'a> {
    /// The nodes, free (no fixed DOF), increasing.
    pub nodes: &'a [u32],
    /// `q = A p` on the rows of `nodes` (the finest operator; the rest of `q` is scratch),
    /// for `p` zero on fixed DOFs.
    pub apply: OperatorFn<'a>,
}

/// Level operators from the finest down to level 0 (index = lattice level).
pub struct LevelOperators {
    pub levels: Vec<Level>,
}

impl LevelOperators {
    /// Builds every level from the fine system `fine` (pattern + values) and the fine
    /// fixed mask.
    #[cfg(test)]
    pub fn new(levels: &dyn Levels, fine: BlockSparseMatrix, fine_fixed: &[bool], params: &MultigridParams) -> Self {
        Self::new_with(levels, fine, fine_fixed, params, None)
    }

    /// As [`new`](Self::new); `fine_apply` (`q = A p` of the unmasked `fine`, e.g.
    /// matrix-free) runs the finest level's power iteration, the costliest set-up step.
    pub fn new_with(hierarchy: &dyn Levels, fine: BlockSparseMatrix, fine_fixed: &[bool], params: &MultigridParams, fine_apply: Option<OperatorFn<'_>>) -> Self {
        let nl = hierarchy.count();
        let mut levels: Vec<Option<Level>> = (0..nl).map(|_| None).collect();
        let (a, fixed) = masked_level_matrix(fine, fine_fixed.to_vec());
        levels[nl - 1] = Some(Level::new(a, fixed, params, fine_apply));
        for l in (1..nl).rev() {
            let fine_level = levels[l].as_ref().expect("built");
            let coarse_fixed = coarse_mask(hierarchy, l, &fine_level.fixed);
            let (a, fixed) = galerkin_product(hierarchy, l, &fine_level.a, &fine_level.fixed, coarse_fixed);
            levels[l - 1] = Some(Level::new(a, fixed, params, None));
        }
        Self { levels: levels.into_iter().map(|l| l.expect("built")).collect() }
    }
}

/// A coarse DOF is fixed when its copy on the finer level (a single parent of weight 1) is
/// fixed.
fn coarse_mask(levels: &dyn Levels, l: usize, fine_fixed: &[bool]) -> Vec<bool> {
    let fine = levels.prolongation(l);
    let mut mask = vec![false; 3 * levels.nodes(l - 1)];
    for v in 0..fine.rows() {
        let (a, b) = (fine.ptr[v] as usize, fine.ptr[v + 1] as usize);
        if b - a == 1 && fine.w[a] == 1.0 {
            let p = fine.idx[a] as usize;
            for c in 0..3 {
                mask[3 * p + c] = fine_fixed[3 * v + c];
            }
        }
    }
    mask
}

/// `y_l += P̃ x_{l−1}` (prolongation, masked on fixed fine DOFs).
pub fn prolongate_add(levels: &dyn Levels, l: usize, coarse: &[f64], fine: &mut [f64], fine_fixed: &[bool]) {
    use rayon::prelude::*;
    let lv = levels.prolongation(l);
    fine.par_chunks_mut(3).enumerate().with_min_len(1024).for_each(|(v, y)| {
        let (a, b) = (lv.ptr[v] as usize, lv.ptr[v + 1] as usize);
        let mut s = [0.0; 3];
        for e in a..b {
            let p = 3 * lv.idx[e] as usize;
            let w = lv.w[e];
            s[0] += w * coarse[p];
            s[1] += w * coarse[p + 1];
            s[2] += w * coarse[p + 2];
        }
        for c in 0..3 {
            if !fine_fixed[3 * v + c] {
                y[c] += s[c];
            }
        }
    });
}

/// `x_{l−1} = P̃ᵀ r_l` (restriction), masked on fixed DOFs of both levels.
pub fn restrict(levels: &dyn Levels, l: usize, fine: &[f64], fine_fixed: &[bool], coarse: &mut [f64], coarse_fixed: &[bool]) {
    let lv = levels.prolongation(l);
    coarse.iter_mut().for_each(|x| *x = 0.0);
    for v in 0..lv.rows() {
        let r = [
            if fine_fixed[3 * v] { 0.0 } else { fine[3 * v] },
            if fine_fixed[3 * v + 1] { 0.0 } else { fine[3 * v + 1] },
            if fine_fixed[3 * v + 2] { 0.0 } else { fine[3 * v + 2] },
        ];
        for e in lv.ptr[v] as usize..lv.ptr[v + 1] as usize {
            let p = 3 * lv.idx[e] as usize;
            let w = lv.w[e];
            coarse[p] += w * r[0];
            coarse[p + 1] += w * r[1];
            coarse[p + 2] += w * r[2];
        }
    }
    for (x, &f) in coarse.iter_mut().zip(coarse_fixed) {
        if f {
            *x = 0.0;
        }
    }
}

/// Value of triplet `k` of [`coarsest_triplets`]`(ca, shift)` (the same bits), without
/// building them: the blocks' entries row by row. `diagonal[e]`: block `e` is a diagonal
/// one (read only where `shift` is not 0; see [`diagonal_blocks`]).
fn coarsest_triplet_value(ca: &BlockSparseMatrix, shift: f64, diagonal: &[bool], k: usize) -> f64 {
    // (Summed as `triplets` sums its one term: the same bits, −0 included.)
    let v: f64 = [1.0 * ca.vals[k / 9][k % 9]].into_iter().sum();
    if shift != 0.0 && (k % 9) % 4 == 0 && diagonal[k / 9] { v + shift } else { v }
}

/// Which blocks of `a`'s pattern are on the diagonal.
fn diagonal_blocks(a: &BlockSparseMatrix) -> Vec<bool> {
    let mut d = vec![false; a.cols.len()];
    for i in 0..a.n {
        for e in a.row_ptr[i] as usize..a.row_ptr[i + 1] as usize {
            d[e] = a.cols[e] as usize == i;
        }
    }
    d
}

/// Triplets of the coarsest level, with `shift` added to the diagonal entries (one
/// triplet per entry, so a refactorisation gathers the values in place).
fn coarsest_triplets(ca: &BlockSparseMatrix, shift: f64) -> Vec<(usize, usize, f64)> {
    let mut trip = ca.triplets(&[(1.0, &ca.vals)]);
    if shift != 0.0 {
        for t in &mut trip {
            if t.0 == t.1 {
                t.2 += shift;
            }
        }
    }
    trip
}

/// Cholesky factor of the coarsest level on its free DOFs (a fixed DOF's correction is
/// zero) and the diagonal shift it needed: 0, or `1e-10 max diag` when the level is
/// semi-definite (a free body) or a nearly empty vertex's pivot rounds to zero.
///
/// (Without the fixed DOFs the factor is smaller: on the realtime liver 684 of the 885
/// DOFs are free, and the numeric factorisation takes about half the time.)
pub(crate) fn coarsest_solver(ca: &BlockSparseMatrix, fixed: &[bool]) -> (DirectSolver, f64) {
    let n = 3 * ca.n;
    let trip = coarsest_triplets(ca, 0.0);
    match DirectSolver::new(n, &trip, fixed) {
        Ok(s) => (s, 0.0),
        Err(_) => {
            let dmax = trip.iter().filter(|t| t.0 == t.1).map(|t| t.2).fold(0.0f64, f64::max);
            let shift = 1e-10 * dmax.max(1e-300);
            let s = DirectSolver::new(n, &coarsest_triplets(ca, shift), fixed).expect("regularized coarsest operator is positive definite");
            (s, shift)
        }
    }
}

/// The coarsest level's matrix, its Cholesky factor and diagonal shift, moved out of a
/// [`Multigrid`] while a task refreshes them (see [`Multigrid::begin_coarsest_refresh`]).
pub(crate) struct Coarsest {
    pub a: BlockSparseMatrix,
    pub solver: DirectSolver,
    pub shift: f64,
}

/// Where a coarsest-level refresh task leaves its result (or its panic, re-raised by the
/// waiting V-cycle instead of leaving it to wait forever).
pub(crate) type CoarsestSlot = std::sync::Arc<std::sync::Mutex<Option<std::thread::Result<Coarsest>>>>;

/// V-cycle preconditioner.
pub struct Multigrid {
    ops: LevelOperators,
    coarsest: usize,
    /// `None` only while a refresh task holds it (`pending`).
    coarse: Option<DirectSolver>,
    /// A coarsest-level refresh in flight: the V-cycle waits for it at the coarsest level.
    pending: Option<CoarsestSlot>,
    /// Diagonal shift of the coarsest factor (see `coarsest_solver`).
    coarse_shift: f64,
    params: MultigridParams,
    /// Chebyshev degree on the finest level (default `params.smoother_degree`).
    fine_degree: usize,
    /// The first coarse level's first correction while the second one is computed
    /// (`MultigridParams::first_coarse_cycles`).
    first_coarse_correction: Vec<f64>,
    work: Vec<[Vec<f64>; 3]>,
    /// Scratch for the masked fine operator (allocated where first needed, see `level_operator`).
    masked: Vec<f64>,
    /// The finest level's assembled values were freed (see `drop_finest_matrix`).
    finest_dropped: bool,
    /// Point rows on the coarse levels and the values they replaced ([`Self::set_coarse_rows`]).
    coarse_rows: Option<coarse_rows::CoarseRows>,
}

impl Multigrid {
    pub fn new(ops: LevelOperators, params: MultigridParams) -> Self {
        let nl = ops.levels.len();
        let mut coarsest = 0;
        for l in 0..nl {
            if ops.levels[l].a.n * 3 <= params.coarse_max_dofs {
                coarsest = l;
            }
        }
        let (coarse, coarse_shift) = coarsest_solver(&ops.levels[coarsest].a, &ops.levels[coarsest].fixed);
        let work = ops.levels.iter().map(|l| [vec![0.0; 3 * l.a.n], vec![0.0; 3 * l.a.n], vec![0.0; 3 * l.a.n]]).collect();
        let masked = Vec::new();
        let mut ops = ops;
        if params.single_precision_coarse {
            for l in coarsest + 1..nl - 1 {
                let lv = &mut ops.levels[l];
                lv.a32 = Some(BlockSparseF32::from_f64(&lv.a));
            }
        }
        Self { ops, coarsest, coarse: Some(coarse), pending: None, coarse_shift, fine_degree: params.smoother_degree, first_coarse_correction: Vec::new(), params, work, masked, finest_dropped: false, coarse_rows: None }
    }

    /// Moves the coarsest level's matrix and factor out, for a task that refreshes them and
    /// leaves the result in `slot`; until then a V-cycle runs down to the coarsest level
    /// and waits there (see [`finish_coarsest_refresh`](Self::finish_coarsest_refresh)),
    /// so the refactorisation overlaps the finer levels' work.
    pub(crate) fn begin_coarsest_refresh(&mut self, slot: CoarsestSlot) -> Coarsest {
        self.finish_coarsest_refresh();
        let a = std::mem::take(&mut self.ops.levels[self.coarsest].a);
        let solver = self.coarse.take().expect("coarsest factor present");
        self.pending = Some(slot);
        Coarsest { a, solver, shift: self.coarse_shift }
    }

    /// Waits for a refresh begun by [`begin_coarsest_refresh`](Self::begin_coarsest_refresh)
    /// (running it here if no other thread took it yet) and puts its result back.
    pub(crate) fn finish_coarsest_refresh(&mut self) {
        let Some(slot) = self.pending.take() else { return };
        let done = loop {
            if let Some(c) = slot.lock().unwrap_or_else(|e| e.into_inner()).take() {
                break c;
            }
            // The task is in this pool: run pending work (perhaps the task itself) or let
            // the thread running it go on.
            if rayon::yield_now() != Some(rayon::Yield::Executed) {
                std::thread::yield_now();
            }
        };
        let done = done.unwrap_or_else(|panic| std::panic::resume_unwind(panic));
        self.ops.levels[self.coarsest].a = done.a;
        self.coarse = Some(done.solver);
        self.coarse_shift = done.shift;
    }

    /// Whether the first coarse level's correction is a single V-cycle: two cycles were not
    /// asked for, or that level is the coarsest (solved exactly).
    pub fn first_coarse_single_cycle(&self) -> bool {
        self.params.first_coarse_cycles == 1 || self.ops.levels.len() <= self.coarsest + 2
    }

    /// Sets the Chebyshev degree of the finest level's pre- and post-smoother (the coarse
    /// levels keep `MultigridParams::smoother_degree`).
    pub fn set_fine_smoother_degree(&mut self, degree: usize) {
        self.fine_degree = degree.max(1);
    }

    /// The Chebyshev degree of the finest level's smoother.
    #[cfg(test)]
    pub fn fine_smoother_degree(&self) -> usize {
        self.fine_degree
    }

    /// Frees the finest level's assembled values (about 2 KB per fine cell) for callers
    /// that always apply the finest level through [`with_fine`](Self::with_fine); after
    /// this, [`with`](Self::with) must not be used.
    pub fn drop_finest_matrix(&mut self) {
        let top = self.ops.levels.len() - 1;
        if top > self.coarsest {
            let a = &mut self.ops.levels[top].a;
            a.vals = Vec::new();
            a.cols = Vec::new();
            a.row_ptr = vec![0; a.n + 1];
            self.finest_dropped = true;
        }
    }

    /// Frees what only the set-up reads: the double-precision values of the levels applied
    /// in single precision (their `f32` copy is what the V-cycle and a corotated refresh
    /// use) and the kept diagonal blocks. After this, [`with`](Self::with) must not be
    /// used (it would apply the freed finest matrix) and no level can be built from these.
    pub fn release_setup_data(&mut self) {
        for lv in &mut self.ops.levels {
            if lv.a32.is_some() {
                lv.a.vals = Vec::new();
                lv.a.cols = Vec::new();
                lv.a.row_ptr = Vec::new();
            }
            lv.diag_blocks = Vec::new();
        }
    }

    /// Bytes held, by part and level: `(name, bytes)` of each level's matrices, smoother
    /// and masks, the work vectors and the coarsest level's factor (0 while a refresh task
    /// holds it).
    pub fn memory_parts(&self) -> Vec<(String, usize)> {
        let mut out = Vec::new();
        for (l, lv) in self.ops.levels.iter().enumerate().rev() {
            out.push((format!("level {l} matrix f64"), lv.a.bytes()));
            out.push((format!("level {l} matrix f32"), lv.a32.as_ref().map_or(0, |a| a.bytes())));
            out.push((format!("level {l} smoother"), lv.smoother.bytes()));
            out.push((format!("level {l} masks, diagonal"), lv.fixed.len() + 8 * lv.fixed_diag.len() + 4 * lv.fixed_idx.len() + 72 * lv.diag_blocks.len()));
        }
        out.push(("work vectors".into(), self.work.iter().map(|w| 24 * w[0].len()).sum::<usize>() + 8 * self.masked.len()));
        out.push(("coarsest factor".into(), self.coarse.as_ref().map_or(0, |c| c.bytes())));
        out
    }

    #[cfg(test)]
    pub fn coarsest_level(&self) -> usize {
        self.coarsest
    }

    pub fn operators(&self) -> &LevelOperators {
        &self.ops
    }

    /// `x = V(b)` on level `l`, from a zero initial guess; `b` is in `work[l][0]`,
    /// the result is left in `work[l][1]`. On the finest level `fine` (the unmasked
    /// operator, e.g. matrix-free) replaces the assembled matrix when given.
    fn vcycle(&mut self, hierarchy: &dyn Levels, l: usize, fine: Option<OperatorFn<'_>>, local: Option<LocalSmoothing<'_>>) {
        if l == self.coarsest {
            self.finish_coarsest_refresh();
            let [b, x, _] = &mut self.work[l];
            self.coarse.as_ref().expect("coarsest factor present").solve_homogeneous(b, x);
            return;
        }
        let top = l + 1 == self.ops.levels.len();
        let degree = if top { self.fine_degree } else { self.params.smoother_degree };
        {
            let level = &self.ops.levels[l];
            let [b, x, r] = &mut self.work[l];
            let mut apply = level_operator(level, if top { fine } else { None }, &mut self.masked);
            x.iter_mut().for_each(|v| *v = 0.0);
            level.smoother.smooth(&mut apply, b, x, r, degree, true);
            if let Some(local) = local.filter(|_| top) {
                level.smoother.local_step(local.nodes, local.apply, b, x, r);
            }
            // r = b − A x
            apply(x, r);
            for i in 0..r.len() {
                r[i] = b[i] - r[i];
            }
        }
        {
            let (lo, hi) = self.work.split_at_mut(l);
            let fine_fixed = &self.ops.levels[l].fixed;
            let coarse_fixed = &self.ops.levels[l - 1].fixed;
            restrict(hierarchy, l, &hi[0][2], fine_fixed, &mut lo[l - 1][0], coarse_fixed);
        }
        self.vcycle(hierarchy, l - 1, None, None);
        if top && !self.first_coarse_single_cycle() {
            // Second correction on the residual of the first: b ← b − A e₁, e ← e₁ + V(b),
            // i.e. (2V − VAV) r: symmetric, positive definite while λ(VA) < 2 (a V-cycle
            // whose smoother contracts; tested on random vectors, linear and corotated).
            // (The level's right-hand side is not needed after its correction.)
            let c = l - 1;
            let level = &self.ops.levels[c];
            let [b, x, r] = &mut self.work[c];
            match &level.a32 {
                Some(a32) => a32.apply(x, r),
                None => level.a.apply(x, r),
            }
            for (bi, ri) in b.iter_mut().zip(r.iter()) {
                *bi -= ri;
            }
            let e1 = &mut self.first_coarse_correction;
            e1.clear();
            e1.extend_from_slice(x);
            self.vcycle(hierarchy, c, None, None);
            let x = &mut self.work[c][1];
            for (xi, ei) in x.iter_mut().zip(self.first_coarse_correction.iter()) {
                *xi += ei;
            }
        }
        {
            let (lo, hi) = self.work.split_at_mut(l);
            prolongate_add(hierarchy, l, &lo[l - 1][1], &mut hi[0][1], &self.ops.levels[l].fixed);
        }
        let level = &self.ops.levels[l];
        let [b, x, r] = &mut self.work[l];
        // (The local step first: the post-smoother is the pre-smoother's adjoint, which
        // keeps the V-cycle symmetric.)
        if let Some(local) = local.filter(|_| top) {
            level.smoother.local_step(local.nodes, local.apply, b, x, r);
        }
        let mut apply = level_operator(level, if top { fine } else { None }, &mut self.masked);
        level.smoother.smooth(&mut apply, b, x, r, degree, false);
    }

    /// Binds the hierarchy for use as a CG preconditioner.
    #[cfg(test)]
    pub fn with<'a>(&'a mut self, hierarchy: &'a dyn Levels) -> WithHierarchy<'a, Self> {
        WithHierarchy { inner: self, hierarchy, fine: None, local: None }
    }

    /// As [`with`](Self::with), applying the finest level through `fine` (`q = A p` of the
    /// unmasked fine system, the one the multigrid was built from) instead of its assembled
    /// matrix: the matrix-free kernel is several times faster than the block-sparse one.
    pub fn with_fine<'a>(&'a mut self, hierarchy: &'a dyn Levels, fine: OperatorFn<'a>) -> WithHierarchy<'a, Self> {
        WithHierarchy { inner: self, hierarchy, fine: Some(fine), local: None }
    }

    /// As [`with_fine`](Self::with_fine), with one more smoothing step on `local`'s nodes
    /// of the finest level.
    /// Adds `extra` (node, 3×3 row-major block) to the finest level's smoother diagonal,
    /// nodes with a fixed DOF left alone (their rows stay decoupled); returns the blocks
    /// replaced, for [`restore_fine_diagonal`](Self::restore_fine_diagonal). A contact
    /// solve's rows `ρ s² Hᵀ S H` are stiff and local: without their diagonal the
    /// block-Jacobi smoother under-relaxes nothing there and CG must resolve each contact
    /// point's mode on its own.
    pub fn add_fine_diagonal(&mut self, extra: &[(u32, [f64; 9])]) -> Vec<(u32, [f64; 9])> {
        let top = self.ops.levels.len() - 1;
        let level = &mut self.ops.levels[top];
        let mut saved = Vec::with_capacity(extra.len());
        for &(i, e) in extra {
            let n = i as usize;
            if (0..3).any(|c| level.fixed[3 * n + c]) {
                continue;
            }
            let inv = &mut level.smoother.inv_diag[n];
            saved.push((i, *inv));
            let d = smoother::invert3(inv);
            *inv = smoother::invert3(&std::array::from_fn(|k| d[k] + e[k]));
        }
        saved
    }

    /// Puts back the blocks [`add_fine_diagonal`](Self::add_fine_diagonal) replaced.
    pub fn restore_fine_diagonal(&mut self, saved: &[(u32, [f64; 9])]) {
        let top = self.ops.levels.len() - 1;
        let inv = &mut self.ops.levels[top].smoother.inv_diag;
        for &(i, b) in saved {
            inv[i as usize] = b;
        }
    }

    pub fn with_fine_local<'a>(&'a mut self, hierarchy: &'a dyn Levels, fine: OperatorFn<'a>, local: Option<LocalSmoothing<'a>>) -> WithHierarchy<'a, Self> {
        WithHierarchy { inner: self, hierarchy, fine: Some(fine), local }
    }

    fn apply_vcycle(&mut self, hierarchy: &dyn Levels, r: &[f64], z: &mut [f64], fine: Option<OperatorFn<'_>>, local: Option<LocalSmoothing<'_>>) {
        assert!(fine.is_some() || !self.finest_dropped, "the finest matrix was dropped: apply through with_fine");
        let top = self.ops.levels.len() - 1;
        let fixed = &self.ops.levels[top].fixed;
        for (i, (w, &x)) in self.work[top][0].iter_mut().zip(r).enumerate() {
            *w = if fixed[i] { 0.0 } else { x };
        }
        self.vcycle(hierarchy, top, fine, local);
        z.copy_from_slice(&self.work[top][1]);
    }
}

/// A multilevel preconditioner bound to its hierarchy.
pub struct WithHierarchy<'a, T> {
    inner: &'a mut T,
    hierarchy: &'a dyn Levels,
    fine: Option<OperatorFn<'a>>,
    local: Option<LocalSmoothing<'a>>,
}

/// `q = A_l p` of a level with its fixed DOFs decoupled: the assembled (already masked)
/// matrix, or `fine` wrapped as `Π A Π p + diag·(I − Π) p`.
///
/// Inside a V-cycle every vector of a level is zero on its fixed DOFs (the right-hand
/// side is masked, the smoother's decoupled rows keep them at zero, the prolongation is
/// masked), so `Π p = p` and the wrapper needs no masked copy of `p`; the copy is made
/// only when that does not hold.
fn level_operator<'b>(level: &'b Level, fine: Option<OperatorFn<'b>>, scratch: &'b mut Vec<f64>) -> impl FnMut(&[f64], &mut [f64]) + 'b {
    move |p: &[f64], q: &mut [f64]| match fine {
        None => match &level.a32 {
            Some(a32) => a32.apply(p, q),
            None => level.a.apply(p, q),
        },
        Some(f) => {
            let masked = level.fixed_idx.iter().all(|&i| p[i as usize] == 0.0);
            if masked {
                f(p, q);
            } else {
                // (Allocated on first use: inside a V-cycle it never is.)
                scratch.resize(p.len(), 0.0);
                for ((s, &x), &fx) in scratch.iter_mut().zip(p).zip(&level.fixed) {
                    *s = if fx { 0.0 } else { x };
                }
                f(scratch, q);
            }
            for (&i, &d) in level.fixed_idx.iter().zip(&level.fixed_diag) {
                let i = i as usize;
                q[i] = d * p[i];
            }
        }
    }
}

impl Preconditioner for WithHierarchy<'_, Multigrid> {
    fn apply(&mut self, r: &[f64], z: &mut [f64]) {
        self.inner.apply_vcycle(self.hierarchy, r, z, self.fine, self.local)
    }
}
