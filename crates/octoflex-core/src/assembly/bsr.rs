//! Block compressed sparse row matrix with 3×3 blocks (one block per node pair).

use rayon::prelude::*;

/// Square block-sparse matrix: `n` block rows, blocks stored row-major.
#[derive(Debug, Clone, Default)]
pub struct BlockSparseMatrix {
    pub n: usize,
    pub row_ptr: Vec<u32>,
    pub cols: Vec<u32>,
    pub vals: Vec<[f64; 9]>,
}

impl BlockSparseMatrix {
    /// Pattern from element connectivity: every pair of nodes of a cell is coupled.
    /// Returns the matrix (zero values) and, per cell, the block index of each of the
    /// 64 node pairs `(a, b)` at `8a + b`.
    pub fn from_cells(n: usize, cells: &[[u32; 8]]) -> (Self, Vec<[u32; 64]>) {
        // Neighbour lists per row via counting sort of (row, col) pairs.
        let mut pairs: Vec<u64> = Vec::with_capacity(cells.len() * 64);
        for c in cells {
            for &a in c {
                for &b in c {
                    pairs.push(((a as u64) << 32) | b as u64);
                }
            }
        }
        let m = Self::from_pairs(n, pairs);
        let maps = cells
            .par_iter()
            .map(|c| {
                let mut out = [0u32; 64];
                for a in 0..8 {
                    for b in 0..8 {
                        out[8 * a + b] = m.block_index(c[a] as usize, c[b] as usize).expect("pattern has the pair");
                    }
                }
                out
            })
            .collect();
        (m, maps)
    }

    /// Pattern (zero values) from block coordinates packed as `(row << 32) | col`, in any
    /// order and with repeats.
    pub fn from_pairs(n: usize, mut pairs: Vec<u64>) -> Self {
        pairs.par_sort_unstable();
        pairs.dedup();
        let mut row_ptr = vec![0u32; n + 1];
        let mut cols = Vec::with_capacity(pairs.len());
        for &p in &pairs {
            row_ptr[(p >> 32) as usize + 1] += 1;
            cols.push(p as u32);
        }
        for i in 0..n {
            row_ptr[i + 1] += row_ptr[i];
        }
        Self { n, vals: vec![[0.0; 9]; cols.len()], row_ptr, cols }
    }

    /// Index of block `(i, j)` if present.
    pub fn block_index(&self, i: usize, j: usize) -> Option<u32> {
        let (a, b) = (self.row_ptr[i] as usize, self.row_ptr[i + 1] as usize);
        self.cols[a..b].binary_search(&(j as u32)).ok().map(|k| (a + k) as u32)
    }

    /// `y = A x` (both of length `3n`), parallel over block rows.
    pub fn apply(&self, x: &[f64], y: &mut [f64]) {
        self.apply_combined(&[(1.0, &self.vals)], x, y);
    }

    /// `y = Σ_k s_k A_k x` for several value arrays sharing this pattern.
    pub fn apply_combined(&self, terms: &[(f64, &Vec<[f64; 9]>)], x: &[f64], y: &mut [f64]) {
        const ROWS: usize = 256;
        y.par_chunks_mut(3 * ROWS).enumerate().for_each(|(chunk, ys)| {
            let r0 = chunk * ROWS;
            for (ri, yr) in ys.chunks_mut(3).enumerate() {
                let i = r0 + ri;
                let (a, b) = (self.row_ptr[i] as usize, self.row_ptr[i + 1] as usize);
                let mut acc = [0.0; 3];
                for &(s, vals) in terms {
                    let mut t = [0.0; 3];
                    for e in a..b {
                        let j = 3 * self.cols[e] as usize;
                        let blk = &vals[e];
                        let (x0, x1, x2) = (x[j], x[j + 1], x[j + 2]);
                        t[0] += blk[0] * x0 + blk[1] * x1 + blk[2] * x2;
                        t[1] += blk[3] * x0 + blk[4] * x1 + blk[5] * x2;
                        t[2] += blk[6] * x0 + blk[7] * x1 + blk[8] * x2;
                    }
                    acc[0] += s * t[0];
                    acc[1] += s * t[1];
                    acc[2] += s * t[2];
                }
                yr.copy_from_slice(&acc);
            }
        });
    }

    /// Diagonal 3×3 blocks of `Σ s_k A_k`.
    pub fn diagonal_blocks(&self, terms: &[(f64, &Vec<[f64; 9]>)]) -> Vec<[f64; 9]> {
        (0..self.n)
            .map(|i| {
                let k = self.block_index(i, i).expect("diagonal block present") as usize;
                let mut d = [0.0; 9];
                for &(s, vals) in terms {
                    for q in 0..9 {
                        d[q] += s * vals[k][q];
                    }
                }
                d
            })
            .collect()
    }

    /// Scalar triplets `(row, col, value)` of `Σ s_k A_k` (for export and direct solves).
    pub fn triplets(&self, terms: &[(f64, &Vec<[f64; 9]>)]) -> Vec<(usize, usize, f64)> {
        let mut out = Vec::with_capacity(self.cols.len() * 9);
        for i in 0..self.n {
            for e in self.row_ptr[i] as usize..self.row_ptr[i + 1] as usize {
                let j = self.cols[e] as usize;
                for p in 0..3 {
                    for q in 0..3 {
                        let v: f64 = terms.iter().map(|&(s, vals)| s * vals[e][3 * p + q]).sum();
                        out.push((3 * i + p, 3 * j + q, v));
                    }
                }
            }
        }
        out
    }

    /// Bytes held by the pattern and one value array.
    pub fn bytes(&self) -> usize {
        self.row_ptr.len() * 4 + self.cols.len() * 4 + self.vals.len() * 72
    }
}

/// A [`BlockSparseMatrix`] with its values rounded to `f32`, applied to `f64` vectors
/// (accumulation in `f64`): half the bytes per block. For operators that only need to be
/// close — the coarse levels of a multigrid preconditioner. Rounding each entry keeps a
/// symmetric matrix exactly symmetric.
#[derive(Debug, Clone, Default)]
pub struct BlockSparseF32 {
    pub row_ptr: Vec<u32>,
    pub cols: Vec<u32>,
    pub vals: Vec<[f32; 9]>,
}

impl BlockSparseF32 {
    pub fn from_f64(a: &BlockSparseMatrix) -> Self {
        Self { row_ptr: a.row_ptr.clone(), cols: a.cols.clone(), vals: a.vals.iter().map(|b| b.map(|v| v as f32)).collect() }
    }

    /// `y = A x` (both of length `3n`), parallel over block rows.
    pub fn apply(&self, x: &[f64], y: &mut [f64]) {
        const ROWS: usize = 256;
        y.par_chunks_mut(3 * ROWS).enumerate().for_each(|(chunk, ys)| {
            let r0 = chunk * ROWS;
            for (ri, yr) in ys.chunks_mut(3).enumerate() {
                let i = r0 + ri;
                let (a, b) = (self.row_ptr[i] as usize, self.row_ptr[i + 1] as usize);
                let mut t = [0.0f64; 3];
                for e in a..b {
                    let j = 3 * self.cols[e] as usize;
                    let k = &self.vals[e];
                    let (x0, x1, x2) = (x[j], x[j + 1], x[j + 2]);
                    t[0] += k[0] as f64 * x0 + k[1] as f64 * x1 + k[2] as f64 * x2;
                    t[1] += k[3] as f64 * x0 + k[4] as f64 * x1 + k[5] as f64 * x2;
                    t[2] += k[6] as f64 * x0 + k[7] as f64 * x1 + k[8] as f64 * x2;
                }
                yr.copy_from_slice(&t);
            }
        });
    }

    pub fn bytes(&self) -> usize {
        self.row_ptr.len() * 4 + self.cols.len() * 4 + self.vals.len() * 36
    }
}
