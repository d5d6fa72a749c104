//! Multigrid V-cycle on an adaptive leaf set.
//!
//! Level `K` is the leaf set itself; level `k − 1` clamps every leaf finer than
//! `cap_k − 1` to its ancestor there, so the spaces are nested and the prolongation
//! `P_k` (evaluate the level-`(k−1)` field at the free nodes of level `k`, hanging
//! constraints included) is exact. Coarse operators are Galerkin products
//! `A_{k−1} = P̃ᵀ A_k P̃` with `P̃` masked on constrained DOFs, as in the uniform
//! multigrid ([`crate::solver::multigrid`]), with the same Chebyshev smoother before
//! and after the coarse correction (so the cycle is symmetric positive definite) and a
//! sparse Cholesky solve on the coarsest level.

use super::mesh::AdaptiveMesh;
use crate::assembly::{BlockSparseF32, BlockSparseMatrix};
use crate::solver::cg::Preconditioner;
use crate::solver::direct::DirectSolver;
use crate::solver::multigrid::{coarsest_solver, masked_block, masked_level_matrix, Chebyshev, MultigridParams};
use rayon::prelude::*;

/// Scalar-weight prolongation rows (fine free node → coarse free nodes), CSR.
#[derive(Debug, Clone)]
struct Prolongation {
    ptr: Vec<u32>,
    idx: Vec<u32>,
    w: Vec<f64>,
    coarse_n: usize,
}

impl Prolongation {
    fn between(fine: &AdaptiveMesh, coarse: &AdaptiveMesh) -> Self {
        let rows: Vec<Vec<(u32, f64)>> = (0..fine.free_count())
            .into_par_iter()
            .map(|i| coarse.expansion_at_lattice_point(fine.free_node_coords(i)).expect("nested leaf sets: every fine node lies in a coarse leaf"))
            .collect();
        let mut ptr = vec![0u32];
        let (mut idx, mut w) = (Vec::new(), Vec::new());
        for r in rows {
            for (j, x) in r {
                if x != 0.0 {
                    idx.push(j);
                    w.push(x);
                }
            }
            ptr.push(idx.len() as u32);
        }
        Self { ptr, idx, w, coarse_n: coarse.free_count() }
    }

    fn row(&self, i: usize) -> impl Iterator<Item = (u32, f64)> + '_ {
        let (a, b) = (self.ptr[i] as usize, self.ptr[i + 1] as usize);
        self.idx[a..b].iter().copied().zip(self.w[a..b].iter().copied())
    }

    fn rows(&self) -> usize {
        self.ptr.len() - 1
    }

    /// Transposed rows (coarse node → fine nodes), in fine order.
    fn transpose(&self) -> Vec<Vec<(u32, f64)>> {
        let mut t = vec![Vec::new(); self.coarse_n];
        for i in 0..self.rows() {
            for (j, w) in self.row(i) {
                t[j as usize].push((i as u32, w));
            }
        }
        t
    }
}

struct Level {
    a: BlockSparseMatrix,
    /// `a` in single precision, applied by the smoother and the V-cycle residual on every
    /// level but the coarsest (half the bytes of a memory-bound product; the cycle stays a
    /// fixed symmetric operator, so CG, which applies the exact `f64` system, converges to
    /// the same solution).
    a32: BlockSparseF32,
    fixed: Vec<bool>,
    smoother: Chebyshev,
    work: [Vec<f64>; 3],
}

/// The adaptive V-cycle (a CG preconditioner).
pub struct AdaptiveMultigrid {
    levels: Vec<Level>,
    /// `prolong[k]` maps level `k` to level `k + 1`.
    prolong: Vec<Prolongation>,
    coarse: DirectSolver,
    degree: usize,
}

impl AdaptiveMultigrid {
    /// `fine` is the finest level's system (unmasked) on `meshes.last()`; `meshes` run
    /// coarse to fine.
    pub fn new(meshes: &[&AdaptiveMesh], fine: BlockSparseMatrix, fine_fixed: &[bool], params: &MultigridParams) -> Self {
        let nl = meshes.len();
        let prolong: Vec<Prolongation> = (1..nl).map(|k| Prolongation::between(meshes[k], meshes[k - 1])).collect();
        let mut mats: Vec<(BlockSparseMatrix, Vec<bool>)> = Vec::with_capacity(nl);
        mats.push(masked_level_matrix(fine, fine_fixed.to_vec()));
        for k in (1..nl).rev() {
            let (a, fixed) = mats.last().expect("finer level");
            let p = &prolong[k - 1];
            let coarse_fixed = coarse_mask(p, fixed);
            let c = galerkin(a, fixed, p);
            mats.push(masked_level_matrix(c, coarse_fixed));
        }
        mats.reverse();
        let (ca, ca_fixed) = &mats[0];
        let (coarse, _) = coarsest_solver(ca, ca_fixed);
        let levels = mats
            .into_iter()
            .map(|(a, fixed)| {
                let smoother = Chebyshev::new(&a, params);
                let n = 3 * a.n;
                let a32 = BlockSparseF32::from_f64(&a);
                Level { a, a32, fixed, smoother, work: [vec![0.0; n], vec![0.0; n], vec![0.0; n]] }
            })
            .collect();
        Self { levels, prolong, coarse, degree: params.smoother_degree }
    }

    /// Number of levels and DOFs per level (coarse first).
    pub fn level_dofs(&self) -> Vec<usize> {
        self.levels.iter().map(|l| 3 * l.a.n).collect()
    }

    pub fn bytes(&self) -> usize {
        self.levels.iter().map(|l| l.a.bytes() + l.a32.bytes() + l.smoother.bytes() + 24 * l.work[0].len() + l.fixed.len()).sum::<usize>()
            + self.prolong.iter().map(|p| 12 * p.idx.len() + 4 * p.ptr.len()).sum::<usize>()
    }

    fn vcycle(&mut self, k: usize) {
        if k == 0 {
            let [b, x, _] = &mut self.levels[0].work;
            self.coarse.solve_homogeneous(b, x);
            return;
        }
        {
            let level = &mut self.levels[k];
            let a = &level.a32;
            let [b, x, r] = &mut level.work;
            let mut apply = |p: &[f64], q: &mut [f64]| a.apply(p, q);
            x.iter_mut().for_each(|v| *v = 0.0);
            level.smoother.smooth(&mut apply, b, x, r, self.degree, true);
            apply(x, r);
            for i in 0..r.len() {
                r[i] = b[i] - r[i];
            }
        }
        {
            let (lo, hi) = self.levels.split_at_mut(k);
            let (fine, coarse) = (&hi[0], &mut lo[k - 1]);
            let p = &self.prolong[k - 1];
            let cb = &mut coarse.work[0];
            cb.iter_mut().for_each(|v| *v = 0.0);
            let r = &fine.work[2];
            for i in 0..p.rows() {
                for (j, w) in p.row(i) {
                    for c in 0..3 {
                        if !fine.fixed[3 * i + c] {
                            cb[3 * j as usize + c] += w * r[3 * i + c];
                        }
                    }
                }
            }
            for (x, &f) in cb.iter_mut().zip(&coarse.fixed) {
                if f {
                    *x = 0.0;
                }
            }
        }
        self.vcycle(k - 1);
        {
            let (lo, hi) = self.levels.split_at_mut(k);
            let (fine, coarse) = (&mut hi[0], &lo[k - 1]);
            let p = &self.prolong[k - 1];
            let cx = &coarse.work[1];
            let fixed = &fine.fixed;
            fine.work[1].par_chunks_mut(3).enumerate().with_min_len(512).for_each(|(i, y)| {
                let mut s = [0.0; 3];
                for (j, w) in p.row(i) {
                    for c in 0..3 {
                        s[c] += w * cx[3 * j as usize + c];
                    }
                }
                for c in 0..3 {
                    if !fixed[3 * i + c] {
                        y[c] += s[c];
                    }
                }
            });
        }
        let level = &mut self.levels[k];
        let a = &level.a32;
        let [b, x, r] = &mut level.work;
        let mut apply = |p: &[f64], q: &mut [f64]| a.apply(p, q);
        level.smoother.smooth(&mut apply, b, x, r, self.degree, false);
    }
}

impl Preconditioner for AdaptiveMultigrid {
    fn apply(&mut self, r: &[f64], z: &mut [f64]) {
        let top = self.levels.len() - 1;
        {
            let level = &mut self.levels[top];
            for (i, (w, &x)) in level.work[0].iter_mut().zip(r).enumerate() {
                *w = if level.fixed[i] { 0.0 } else { x };
            }
        }
        self.vcycle(top);
        z.copy_from_slice(&self.levels[top].work[1]);
    }
}

/// A coarse DOF is fixed when the fine node at the same place (a single weight-1 row) is.
fn coarse_mask(p: &Prolongation, fine_fixed: &[bool]) -> Vec<bool> {
    let mut mask = vec![false; 3 * p.coarse_n];
    for i in 0..p.rows() {
        let (a, b) = (p.ptr[i] as usize, p.ptr[i + 1] as usize);
        if b - a == 1 && p.w[a] == 1.0 {
            let j = p.idx[a] as usize;
            for c in 0..3 {
                mask[3 * j + c] = fine_fixed[3 * i + c];
            }
        }
    }
    mask
}

/// `C = P̃ᵀ A P̃` with the fixed fine DOFs removed (`A` already masked). Each coarse row is
/// summed by one thread in a fixed order, so the result does not depend on the thread count.
fn galerkin(a: &BlockSparseMatrix, fixed: &[bool], p: &Prolongation) -> BlockSparseMatrix {
    let pt = p.transpose();
    let rows: Vec<(Vec<u32>, Vec<[f64; 9]>)> = pt
        .par_iter()
        .map(|fine_rows| {
            let mut acc: Vec<(u32, [f64; 9])> = Vec::new();
            for &(i, wi) in fine_rows {
                let i = i as usize;
                for e in a.row_ptr[i] as usize..a.row_ptr[i + 1] as usize {
                    let j = a.cols[e] as usize;
                    let blk = masked_block(a.vals[e], i, j, fixed);
                    if blk.iter().all(|&x| x == 0.0) {
                        continue;
                    }
                    for (q, wj) in p.row(j) {
                        let w = wi * wj;
                        acc.push((q, std::array::from_fn(|t| w * blk[t])));
                    }
                }
            }
            acc.sort_by_key(|x| x.0);
            let mut cols: Vec<u32> = Vec::new();
            let mut vals: Vec<[f64; 9]> = Vec::new();
            for (q, b) in acc {
                if cols.last() == Some(&q) {
                    let v = vals.last_mut().expect("same column");
                    for t in 0..9 {
                        v[t] += b[t];
                    }
                } else {
                    cols.push(q);
                    vals.push(b);
                }
            }
            (cols, vals)
        })
        .collect();
    let n = p.coarse_n;
    let mut row_ptr = vec![0u32; n + 1];
    let mut cols = Vec::new();
    let mut vals = Vec::new();
    for (i, (c, v)) in rows.into_iter().enumerate() {
        // Keep an (empty) diagonal so masking finds it.
        if c.binary_search(&(i as u32)).is_err() {
            let pos = c.partition_point(|&x| x < i as u32);
            let mut c = c;
            let mut v = v;
            c.insert(pos, i as u32);
            v.insert(pos, [0.0; 9]);
            cols.extend(c);
            vals.extend(v);
        } else {
            cols.extend(c);
            vals.extend(v);
        }
        row_ptr[i + 1] = cols.len() as u32;
    }
    BlockSparseMatrix { n, row_ptr, cols, vals }
}
