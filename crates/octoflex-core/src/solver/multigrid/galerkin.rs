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

/// `P̃ᵀ A P̃` from level `l` to `l − 1` (`a` already masked), then masked with
/// `coarse_fixed`.
pub fn galerkin_product(hierarchy: &Hierarchy, l: usize, a: &BlockSparseMatrix, fine_fixed: &[bool], coarse_fixed: Vec<bool>) -> (BlockSparseMatrix, Vec<bool>) {
    let fine = &hierarchy.levels[l];
    let coarse_lv = &hierarchy.levels[l - 1];
    let (mut c, _) = BlockSparseMatrix::from_cells(coarse_lv.keys.len(), &coarse_lv.cell_corners);
    for i in 0..a.n {
        let (pa, pb) = (fine.parent_ptr[i] as usize, fine.parent_ptr[i + 1] as usize);
        for e in a.row_ptr[i] as usize..a.row_ptr[i + 1] as usize {
            let j = a.cols[e] as usize;
            let mut blk = a.vals[e];
            // P̃ masks fixed fine DOFs (rows of P̃).
            for p in 0..3 {
                for q in 0..3 {
                    if fine_fixed[3 * i + p] || fine_fixed[3 * j + q] {
                        blk[3 * p + q] = 0.0;
                    }
                }
            }
            if blk.iter().all(|&x| x == 0.0) {
                continue;
            }
            let (qa, qb) = (fine.parent_ptr[j] as usize, fine.parent_ptr[j + 1] as usize);
            for s in pa..pb {
                let p = fine.parent_idx[s] as usize;
                let wp = fine.parent_w[s];
                let row = c.row_ptr[p] as usize..c.row_ptr[p + 1] as usize;
                for t in qa..qb {
                    let q = fine.parent_idx[t];
                    let w = wp * fine.parent_w[t];
                    let k = row.start + c.cols[row.clone()].binary_search(&q).expect("Galerkin pattern within coarse cell pattern");
                    let dst = &mut c.vals[k];
                    for m in 0..9 {
                        dst[m] += w * blk[m];
                    }
                }
            }
        }
    }
    masked_level_matrix(c, coarse_fixed)
}
