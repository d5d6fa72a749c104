//! Galerkin coarse operators `A_{l−1} = P̃ᵀ A_l P̃` on the block-sparse pattern of the
//! coarse level's cells, and the masking of constrained DOFs.

use crate::assembly::BlockSparseMatrix;
use crate::hierarchy::Levels;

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
/// depend on the number of threads. The coarse pattern is the coarse cells' where the
/// level has cells, else the product's own.
pub fn galerkin_product(levels: &dyn Levels, l: usize, a: &BlockSparseMatrix, fine_fixed: &[bool], coarse_fixed: Vec<bool>) -> (BlockSparseMatrix, Vec<bool>) {
    use rayon::prelude::*;
    let fine = levels.prolongation(l);
    let nc = levels.nodes(l - 1);
    // Children of every coarse vertex (the transpose of the prolongation), CSR.
    let mut child_ptr = vec![0u32; nc + 1];
    for &p in fine.idx {
        child_ptr[p as usize + 1] += 1;
    }
    for p in 0..nc {
        child_ptr[p + 1] += child_ptr[p];
    }
    let mut fill = child_ptr.clone();
    let mut children = vec![(0u32, 0.0f64); fine.idx.len()];
    for i in 0..a.n {
        for (p, w) in fine.row(i) {
            children[fill[p as usize] as usize] = (i as u32, w);
            fill[p as usize] += 1;
        }
    }
    // The contributions of coarse row `p` in summation order: (coarse column, block).
    let contributions = |p: usize, mut add: Box<dyn FnMut(u32, [f64; 9]) + '_>| {
        for &(i, wp) in &children[child_ptr[p] as usize..child_ptr[p + 1] as usize] {
            let i = i as usize;
            for e in a.row_ptr[i] as usize..a.row_ptr[i + 1] as usize {
                let j = a.cols[e] as usize;
                // P̃ masks fixed fine DOFs (rows of P̃).
                let blk = masked_block(a.vals[e], i, j, fine_fixed);
                if blk.iter().all(|&x| x == 0.0) {
                    continue;
                }
                for (q, wq) in fine.row(j) {
                    let w = wp * wq;
                    add(q, std::array::from_fn(|m| w * blk[m]));
                }
            }
        }
    };
    let c = match levels.cells(l - 1) {
        Some(cells) => {
            let (mut c, _) = BlockSparseMatrix::from_cells(nc, cells);
            let rows: Vec<Vec<[f64; 9]>> = (0..nc)
                .into_par_iter()
                .with_min_len(64)
                .map(|p| {
                    let cols = &c.cols[c.row_ptr[p] as usize..c.row_ptr[p + 1] as usize];
                    let mut acc = vec![[0.0f64; 9]; cols.len()];
                    contributions(
                        p,
                        Box::new(|q, b| {
                            let k = cols.binary_search(&q).expect("Galerkin pattern within coarse cell pattern");
                            for m in 0..9 {
                                acc[k][m] += b[m];
                            }
                        }),
                    );
                    acc
                })
                .collect();
            for (p, row) in rows.into_iter().enumerate() {
                c.vals[c.row_ptr[p] as usize..c.row_ptr[p + 1] as usize].copy_from_slice(&row);
            }
            c
        }
        None => {
            let rows: Vec<(Vec<u32>, Vec<[f64; 9]>)> = (0..nc)
                .into_par_iter()
                .with_min_len(64)
                .map_init(
                    || vec![u32::MAX; nc],
                    |slot, p| {
                    // Each column's blocks summed in contribution order into its slot (`slot[q]`,
                    // reset after the row), then the columns sorted.
                    let mut acc: Vec<(u32, [f64; 9])> = Vec::new();
                    contributions(
                        p,
                        Box::new(|q, b| match slot[q as usize] {
                            u32::MAX => {
                                slot[q as usize] = acc.len() as u32;
                                acc.push((q, b));
                            }
                            k => {
                                let v = &mut acc[k as usize].1;
                                for t in 0..9 {
                                    v[t] += b[t];
                                }
                            }
                        }),
                    );
                    for &(q, _) in &acc {
                        slot[q as usize] = u32::MAX;
                    }
                    acc.sort_unstable_by_key(|x| x.0);
                    let (mut cols, mut vals): (Vec<u32>, Vec<[f64; 9]>) = acc.into_iter().unzip();
                    // Keep an (empty) diagonal so masking finds it.
                    if let Err(pos) = cols.binary_search(&(p as u32)) {
                        cols.insert(pos, p as u32);
                        vals.insert(pos, [0.0; 9]);
                    }
                    (cols, vals)
                },
                )
                .collect();
            let mut row_ptr = vec![0u32; nc + 1];
            let (mut cols, mut vals) = (Vec::new(), Vec::new());
            for (p, (c, v)) in rows.into_iter().enumerate() {
                cols.extend(c);
                vals.extend(v);
                row_ptr[p + 1] = cols.len() as u32;
            }
            BlockSparseMatrix { n: nc, row_ptr, cols, vals }
        }
    };
    masked_level_matrix(c, coarse_fixed)
}
