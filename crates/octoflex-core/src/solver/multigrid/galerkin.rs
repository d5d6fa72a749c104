//! Galerkin coarse operators `A_{l−1} = P̃ᵀ A_l P̃` on the block-sparse pattern of the
//! coarse level's cells, and the masking of constrained DOFs.

use crate::assembly::BlockSparseMatrix;
use crate::hierarchy::Hierarchy;

/// Decouples fixed DOFs: zero their rows and columns, keep the diagonal entry (or 1 if it
/// vanishes) so smoothers and direct solves stay well-defined. Also marks DOFs with a zero
/// diagonal (no stiffness at all) as fixed.
pub fn masked_level_matrix(mut a: BlockSparseMatrix, mut fixed: Vec<bool>) -> (BlockSparseMatrix, Vec<bool>) {
    let n = a.n;
    let mut dmax = 0.0f64;
    for i in 0..n {
        let k = a.block_index(i, i).expect("diagonal present") as usize;
        for c in 0..3 {
            dmax = dmax.max(a.vals[k][4 * c].abs());
        }
    }
    for i in 0..n {
        let k = a.block_index(i, i).expect("diagonal present") as usize;
        for c in 0..3 {
            if a.vals[k][4 * c] <= 1e-14 * dmax {
                fixed[3 * i + c] = true;
            }
        }
    }
    for i in 0..n {
        for e in a.row_ptr[i] as usize..a.row_ptr[i + 1] as usize {
            let j = a.cols[e] as usize;
            let blk = &mut a.vals[e];
            for p in 0..3 {
                for q in 0..3 {
                    if fixed[3 * i + p] || fixed[3 * j + q] {
                        if i == j && p == q {
                            if blk[3 * p + q] <= 1e-14 * dmax {
                                blk[3 * p + q] = dmax.max(1.0);
                            }
                        } else {
                            blk[3 * p + q] = 0.0;
                        }
                    }
                }
            }
        }
    }
    (a, fixed)
}

/// Block `(i, j)` with the rows and columns of fixed DOFs zeroed (`Π A Π`).
#[inline]
pub fn masked_block(mut blk: [f64; 9], i: usize, j: usize, fixed: &[bool]) -> [f64; 9] {
    for r in 0..3 {
        for c in 0..3 {
            if fixed[3 * i + r] || fixed[3 * j + c] {
                blk[3 * r + c] = 0.0;
            }
        }
    }
    blk
}

/// `P̃ᵀ A P̃` from level `l` to `l − 1` (`a` already masked), then masked with
/// `coarse_fixed`.
///
/// Row by coarse row, in parallel: `C_pq = Σ_{i child of p} w_pi Σ_j A_ij Σ_{q parent of j} w_qj`.
/// Every coarse row is summed by one thread in a fixed order, so the result does not
/// depend on the number of threads.
pub fn galerkin_product(hierarchy: &Hierarchy, l: usize, a: &BlockSparseMatrix, fine_fixed: &[bool], coarse_fixed: Vec<bool>) -> (BlockSparseMatrix, Vec<bool>) {
    use rayon::prelude::*;
    let fine = &hierarchy.levels[l];
    let coarse_lv = &hierarchy.levels[l - 1];
    let nc = coarse_lv.keys.len();
    let (mut c, _) = BlockSparseMatrix::from_cells(nc, &coarse_lv.cell_corners);
    // Children of every coarse vertex (the transpose of the prolongation), CSR.
    let mut child_ptr = vec![0u32; nc + 1];
    for &p in &fine.parent_idx {
        child_ptr[p as usize + 1] += 1;
    }
    for p in 0..nc {
        child_ptr[p + 1] += child_ptr[p];
    }
    let mut fill = child_ptr.clone();
    let mut children = vec![(0u32, 0.0f64); fine.parent_idx.len()];
    for i in 0..a.n {
        for e in fine.parent_ptr[i] as usize..fine.parent_ptr[i + 1] as usize {
            let p = fine.parent_idx[e] as usize;
            children[fill[p] as usize] = (i as u32, fine.parent_w[e]);
            fill[p] += 1;
        }
    }
    let rows: Vec<Vec<[f64; 9]>> = (0..nc)
        .into_par_iter()
        .with_min_len(64)
        .map(|p| {
            let cols = &c.cols[c.row_ptr[p] as usize..c.row_ptr[p + 1] as usize];
            let mut acc = vec![[0.0f64; 9]; cols.len()];
            for &(i, wp) in &children[child_ptr[p] as usize..child_ptr[p + 1] as usize] {
                let i = i as usize;
                for e in a.row_ptr[i] as usize..a.row_ptr[i + 1] as usize {
                    let j = a.cols[e] as usize;
                    // P̃ masks fixed fine DOFs (rows of P̃).
                    let blk = masked_block(a.vals[e], i, j, fine_fixed);
                    if blk.iter().all(|&x| x == 0.0) {
                        continue;
                    }
                    for t in fine.parent_ptr[j] as usize..fine.parent_ptr[j + 1] as usize {
                        let q = fine.parent_idx[t];
                        let w = wp * fine.parent_w[t];
                        let k = cols.binary_search(&q).expect("Galerkin pattern within coarse cell pattern");
                        let dst = &mut acc[k];
                        for m in 0..9 {
                            dst[m] += w * blk[m];
                        }
                    }
                }
            }
            acc
        })
        .collect();
    for (p, row) in rows.into_iter().enumerate() {
        c.vals[c.row_ptr[p] as usize..c.row_ptr[p + 1] as usize].copy_from_slice(&row);
    }
    masked_level_matrix(c, coarse_fixed)
}
