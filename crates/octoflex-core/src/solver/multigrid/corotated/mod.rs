//! Corotated coarse levels: the multigrid of a corotational tangent, refreshed at every
//! linearisation without a Galerkin rebuild.
//!
//! The corotational tangent is `K_T = Σ_f R_f K_f R_fᵀ`, one rotation per fine cell. Its
//! Galerkin coarse operators would need every triple product again at every step. With
//! the nested trilinear prolongation a cell's vertices interpolate from the corners of its
//! parent cell only, so the linear Galerkin stiffness of level `l` is a sum over the
//! level's cells of *condensed* cell matrices
//!
//! ```text
//! K_C = Σ_{c child of C} P_cᵀ Π_{l+1} K_c Π_{l+1} P_c
//! ```
//!
//! (`K_c` the finer level's cell matrix, `P_c` its 24×24 interpolation from `C`'s corners,
//! `Π` the masks of the hierarchy's fixed DOFs). `P_c` acts on every displacement
//! component alike, so it commutes with `I₈ ⊗ R`: where the fine cells under `C` share one
//! rotation `R_C`, the Galerkin product of their rotated matrices is exactly
//! `R_C K_C R_Cᵀ`. Each coarse level is therefore refreshed as
//!
//! ```text
//! A_l = B_l + c_k Σ_C Π_l R_C K_C R_Cᵀ Π_l,      B_l = A_l^lin − c_k Σ_C Π_l K_C Π_l,
//! ```
//!
//! `B_l` holding what rotations leave alone (the Galerkin mass and spring parts, the
//! decoupled fixed rows), `R_C` the polar factor of the fill-weighted sum of the fine
//! rotations under `C`. Where the rotations vary inside a coarse cell, `A_l` approximates
//! the Galerkin operator; it stays symmetric positive definite (positive semi-definite
//! congruent cells plus `B_l`), so the V-cycle remains a valid CG preconditioner. The
//! finest level's block-Jacobi diagonal is refreshed from the caller's rotated diagonal.
//! The Chebyshev intervals stay the linear hierarchy's: a rotation conjugates each cell's
//! matrix and leaves its spectrum unchanged.
//!
//! Cost per refresh: one polar decomposition per coarse cell, 36 rotated 3×3 blocks per
//! coarse cell (about 2000 multiply-adds), one pass over each coarse matrix, and the
//! numeric Cholesky factorisation of the coarsest level.

use super::smoother::invert3;
use super::{coarsest_solver, coarsest_triplet_value, diagonal_blocks, masked_block, CoarsestSlot, Multigrid};
use crate::geometry::lattice::{pack, unpack};
use crate::geometry::octree::Octree;
use crate::hierarchy::Hierarchy;
use rayon::prelude::*;
use std::sync::Arc;

#[cfg(test)]
mod tests;

/// A cell matrix as its 64 row-major 3×3 blocks, block `(a, b)` at `8a + b`.
pub type CellBlocks = [[f64; 9]; 64];

/// The 36 corner pairs `(a, b)`, `a ≤ b`, of a cell's upper block triangle.
pub(super) const UPPER: [(usize, usize); 36] = {
    let mut out = [(0, 0); 36];
    let (mut k, mut a) = (0, 0);
    while a < 8 {
        let mut b = a;
        while b < 8 {
            out[k] = (a, b);
            k += 1;
            b += 1;
        }
        a += 1;
    }
    out
};

/// One corotated coarse level.
struct CoarseLevel {
    /// Condensed unit stiffness of every cell, the blocks of [`UPPER`] component-major
    /// (see [`UpperBlocks`]).
    /// (Each distinct one once, see [`Self::cell`]: cells under the same fill pattern, most
    /// of a body's interior, condense to the same bits. On the realtime liver at Nmax 6
    /// 1970 distinct matrices serve level 5's 5594 cells, so a refresh reads a third.)
    cells: Vec<UpperBlocks>,
    /// Index in `cells` of each cell's condensed stiffness.
    cell_matrix: Vec<u32>,
    /// Corner vertices of every cell.
    corners: Vec<[u32; 8]>,
    /// For every block of the level pattern, its contributions from the cells' rotated
    /// upper blocks (`gather[gather_ptr[e]..gather_ptr[e + 1]]`): `(36 c + k) << 1`, plus 1
    /// where block `k` of cell `c` enters transposed; cell by cell in the order of the
    /// colours (parity of the lattice coordinates), in which they were once added.
    gather_ptr: Vec<u32>,
    gather: Vec<u32>,
    /// Whether a corner of the cell has a fixed DOF (its blocks are masked).
    has_fixed: Vec<bool>,
    /// Parent cell in the next coarser level (unused on the coarsest).
    parent: Vec<u32>,
    /// `B_l` (see the module docs) in the precision the level is applied in.
    base32: Vec<[f32; 9]>,
    base64: Vec<[f64; 9]>,
    /// Index of each vertex's diagonal block.
    diag: Vec<u32>,
}

/// What a [`Multigrid`] built for the linear system needs to follow a corotational tangent.
pub struct CorotatedLevels {
    /// Coarse levels, index = lattice level (empty above the coarsest's range); shared
    /// with the task that refreshes the coarsest level.
    levels: Vec<Option<Arc<CoarseLevel>>>,
    /// The fine cells under each cell of level finest − 1 (`fine_kids[fine_kids_ptr[p]..
    /// fine_kids_ptr[p + 1]]`, increasing), and each fine cell's weight in the rotation
    /// averages.
    fine_kids_ptr: Vec<u32>,
    fine_kids: Vec<u32>,
    fine_weight: Vec<f64>,
    /// Diagonal blocks of the linear finest level (masked).
    fine_diag: Vec<[f64; 9]>,
    /// `c_k` of the system the multigrid was built for.
    ck: f64,
}

/// `R B Rᵀ` for row-major 3×3 `R`, `B` (the reference of [`rotate_upper_portable`]).
#[cfg(test)]
fn rotate_block(r: &[f64; 9], b: &[f64; 9]) -> [f64; 9] {
    let mut t = [0.0; 9];
    for p in 0..3 {
        for q in 0..3 {
            t[3 * p + q] = b[3 * p] * r[3 * q] + b[3 * p + 1] * r[3 * q + 1] + b[3 * p + 2] * r[3 * q + 2];
        }
    }
    let mut o = [0.0; 9];
    for p in 0..3 {
        for q in 0..3 {
            o[3 * p + q] = r[3 * p] * t[q] + r[3 * p + 1] * t[3 + q] + r[3 * p + 2] * t[6 + q];
        }
    }
    o
}

#[inline(always)]
fn transpose(b: &[f64; 9]) -> [f64; 9] {
    [b[0], b[3], b[6], b[1], b[4], b[7], b[2], b[5], b[8]]
}

/// The 36 upper blocks of a cell matrix, component-major: `m[q][k]` is entry `q`
/// (row-major) of block `k` of [`UPPER`]. In this layout one rotation acts on all 36 blocks
/// with the same scalar coefficients, so the loops below run 4 (AVX2) blocks per
/// instruction.
pub(super) type UpperBlocks = [[f64; 36]; 9];

/// The component-major form of 36 row-major blocks.
fn to_upper_blocks(blocks: &[[f64; 9]; 36]) -> UpperBlocks {
    std::array::from_fn(|q| std::array::from_fn(|k| blocks[k][q]))
}

/// The row-major blocks of an [`UpperBlocks`].
fn from_upper_blocks(m: &UpperBlocks) -> [[f64; 9]; 36] {
    std::array::from_fn(|k| std::array::from_fn(|q| m[q][k]))
}

/// `out_k = scale · R B_k Rᵀ` for the 36 blocks: the bits of [`rotate_block`] then the
/// scaling, block by block (the same products and sums in the same order, no FMA), on
/// any instruction set it is compiled for.
#[inline(always)]
fn rotate_upper_portable(r: &[f64; 9], b: &UpperBlocks, scale: f64, out: &mut UpperBlocks) {
    // T_k = B_k Rᵀ: T[p][q] = Σ_j B[p][j] R[q][j].
    let mut t = [[0.0; 36]; 9];
    for p in 0..3 {
        for q in 0..3 {
            let (b0, b1, b2) = (&b[3 * p], &b[3 * p + 1], &b[3 * p + 2]);
            let (r0, r1, r2) = (r[3 * q], r[3 * q + 1], r[3 * q + 2]);
            let dst = &mut t[3 * p + q];
            for k in 0..36 {
                dst[k] = b0[k] * r0 + b1[k] * r1 + b2[k] * r2;
            }
        }
    }
    // O_k = R T_k: O[p][q] = Σ_j R[p][j] T[j][q].
    for p in 0..3 {
        for q in 0..3 {
            let (r0, r1, r2) = (r[3 * p], r[3 * p + 1], r[3 * p + 2]);
            let (t0, t1, t2) = (&t[q], &t[3 + q], &t[6 + q]);
            let dst = &mut out[3 * p + q];
            for k in 0..36 {
                dst[k] = (r0 * t0[k] + r1 * t1[k] + r2 * t2[k]) * scale;
            }
        }
    }
}


/// Trilinear weights of a child cell's corners in its parent's: `p[a][b]`, child corner `a`,
/// parent corner `b`, for the child at offset `o ∈ {0,1}³` in its parent.
pub(super) fn child_interpolation(o: [u32; 3]) -> [[f64; 8]; 8] {
    let mut p = [[0.0; 8]; 8];
    for (a, row) in p.iter_mut().enumerate() {
        let x = [0, 1, 2].map(|d| (o[d] + ((a >> d) & 1) as u32) as f64 / 2.0);
        for (b, w) in row.iter_mut().enumerate() {
            *w = (0..3).map(|d| if (b >> d) & 1 == 1 { x[d] } else { 1.0 - x[d] }).product();
        }
    }
    p
}

/// Zeroes the rows and columns of fixed DOFs of a full cell matrix on `corners`.
pub(super) fn mask_cell(k: &mut CellBlocks, corners: &[u32; 8], fixed: &[bool]) {
    for a in 0..8 {
        for b in 0..8 {
            k[8 * a + b] = masked_block(k[8 * a + b], corners[a] as usize, corners[b] as usize, fixed);
        }
    }
}

/// `out += Pᵀ K P` on the upper blocks, `P = p ⊗ I₃`.
pub(super) fn condense_into(k: &CellBlocks, p: &[[f64; 8]; 8], out: &mut [[f64; 9]; 36]) {
    // T = K P: T[a][b'] = Σ_b K[a][b] p[b][b'].
    let mut t = [[0.0; 9]; 64];
    for a in 0..8 {
        for b in 0..8 {
            let blk = &k[8 * a + b];
            for bp in 0..8 {
                let w = p[b][bp];
                if w != 0.0 {
                    let dst = &mut t[8 * a + bp];
                    for m in 0..9 {
                        dst[m] += w * blk[m];
                    }
                }
            }
        }
    }
    for (k_out, &(ap, bp)) in out.iter_mut().zip(&UPPER) {
        for a in 0..8 {
            let w = p[a][ap];
            if w != 0.0 {
                let src = &t[8 * a + bp];
                for m in 0..9 {
                    k_out[m] += w * src[m];
                }
            }
        }
    }
}

/// The children of every parent cell as CSR (`kids[ptr[p]..ptr[p + 1]]`, in increasing
/// child order) from the parent of every child.
fn children(parent: &[u32], n_parents: usize) -> (Vec<u32>, Vec<u32>) {
    let mut ptr = vec![0u32; n_parents + 1];
    for &p in parent {
        ptr[p as usize + 1] += 1;
    }
    for p in 0..n_parents {
        ptr[p + 1] += ptr[p];
    }
    let mut next = ptr.clone();
    let mut kids = vec![0u32; parent.len()];
    for (c, &p) in parent.iter().enumerate() {
        kids[next[p as usize] as usize] = c as u32;
        next[p as usize] += 1;
    }
    (ptr, kids)
}

/// The full cell matrix from its upper blocks.
pub(super) fn full(upper: &[[f64; 9]; 36]) -> CellBlocks {
    let mut k = [[0.0; 9]; 64];
    for (blk, &(a, b)) in upper.iter().zip(&UPPER) {
        k[8 * a + b] = *blk;
        k[8 * b + a] = transpose(blk);
    }
    k
}

/// The precision a level's block values are kept in.
trait BlockValue: Copy + Send + Sync + std::ops::Add<Output = Self> + 'static {
    /// `x` rounded to `Self`.
    fn from_f64(x: f64) -> Self;
}

impl BlockValue for f64 {
    #[inline(always)]
    fn from_f64(x: f64) -> Self {
        x
    }
}

impl BlockValue for f32 {
    #[inline(always)]
    fn from_f64(x: f64) -> Self {
        x as f32
    }
}

/// `out_k = Π scale · R K_k Rᵀ Π` for the upper blocks `k` of cell `c` of `lv`, rounded
/// to `T` (`Π` masks the rows and columns of fixed DOFs).
#[inline(always)]
fn rotated_cell<T: BlockValue>(lv: &CoarseLevel, c: usize, r: &[f64; 9], scale: f64, fixed: &[bool], out: &mut [[T; 9]]) {
    let corners = &lv.corners[c];
    let masked = lv.has_fixed[c];
    let mut rotated = [[0.0; 36]; 9];
    rotate_upper_portable(r, lv.cell(c), scale, &mut rotated);
    for (k, &(a, b)) in UPPER.iter().enumerate() {
        let mut blk: [f64; 9] = std::array::from_fn(|q| rotated[q][k]);
        if masked {
            // (The transposed block, masked at (b, a), is this one transposed.)
            blk = masked_block(blk, corners[a] as usize, corners[b] as usize, fixed);
        }
        out[k] = blk.map(T::from_f64);
    }
}

/// `out = init + Σ_C Π scale · R_C K_C R_Cᵀ Π` over the cells of `lv` (block values in
/// the level's pattern).
///
/// Two parallel passes instead of one per colour: every cell's rotated upper blocks into
/// a scratch, then every block of the pattern summed from its contributions
/// ([`CoarseLevel::gather`]) and written once. The contributions are summed in the order
/// of the colours, each rounded to `T` first: the bits of adding the cells colour by
/// colour into `init` (a block gets at most one contribution per colour: cells of one
/// colour share no vertex).
fn assemble_rotated<T: BlockValue>(lv: &CoarseLevel, rot: &[[f64; 9]], scale: f64, fixed: &[bool], init: &[[T; 9]], out: &mut [[T; 9]]) {
    // (Allocated per refresh and freed at its end, not kept between steps: on the liver at
    // Nmax 7 it is 46 MB, and the CG iterations after the refresh have no use for it.)
    let mut scratch = vec![[T::from_f64(0.0); 9]; 36 * lv.cell_matrix.len()];
    scratch.par_chunks_mut(36).enumerate().with_min_len(8).for_each(|(c, blocks)| rotated_cell(lv, c, &rot[c], scale, fixed, blocks));
    let scratch = &*scratch;
    out.par_iter_mut().zip(init).enumerate().with_min_len(512).for_each(|(e, (o, i0))| {
        let mut acc = *i0;
        for &g in &lv.gather[lv.gather_ptr[e] as usize..lv.gather_ptr[e + 1] as usize] {
            let b = &scratch[(g >> 1) as usize];
            if g & 1 == 0 {
                for m in 0..9 {
                    acc[m] = acc[m] + b[m];
                }
            } else {
                for p in 0..3 {
                    for q in 0..3 {
                        acc[3 * p + q] = acc[3 * p + q] + b[3 * q + p];
                    }
                }
            }
        }
        *o = acc;
    });
}

/// [`CoarseLevel::gather`] of cells with pattern blocks `blocks` taken colour by colour:
/// `(pointers, contributions)`, `n_blocks` blocks.
fn gather_lists(blocks: &[[u32; 64]], colours: &[Vec<u32>], n_blocks: usize) -> (Vec<u32>, Vec<u32>) {
    let mut count = vec![0u32; n_blocks + 1];
    for colour in colours {
        for &c in colour {
            for &(a, b) in &UPPER {
                count[blocks[c as usize][8 * a + b] as usize + 1] += 1;
                if a != b {
                    count[blocks[c as usize][8 * b + a] as usize + 1] += 1;
                }
            }
        }
    }
    for e in 0..n_blocks {
        count[e + 1] += count[e];
    }
    let ptr = count.clone();
    let mut next = count;
    let mut gather = vec![0u32; ptr[n_blocks] as usize];
    for colour in colours {
        for &c in colour {
            for (k, &(a, b)) in UPPER.iter().enumerate() {
                let src = (36 * c + k as u32) << 1;
                let e = blocks[c as usize][8 * a + b] as usize;
                gather[next[e] as usize] = src;
                next[e] += 1;
                if a != b {
                    let e = blocks[c as usize][8 * b + a] as usize;
                    gather[next[e] as usize] = src | 1;
                    next[e] += 1;
                }
            }
        }
    }
    (ptr, gather)
}

impl CoarseLevel {
    /// The condensed unit stiffness of cell `c`.
    #[inline(always)]
    fn cell(&self, c: usize) -> &UpperBlocks {
        &self.cells[self.cell_matrix[c] as usize]
    }
}

/// The distinct matrices of a sequence of cell matrices (equal bits), in order of first
/// appearance, and the index of each cell's: fed batch by batch, so the cells' matrices
/// are never all held at once (on the liver at Nmax 7 level 6 has 35 291 cells, 7 281
/// distinct: 91 MB against 19 MB).
#[derive(Default)]
struct DistinctCells {
    seen: std::collections::HashMap<u64, Vec<u32>>,
    distinct: Vec<UpperBlocks>,
    index: Vec<u32>,
}

impl DistinctCells {
    fn push(&mut self, m: &UpperBlocks) {
        let bits = m.iter().flatten().fold(0xcbf2_9ce4_8422_2325u64, |h, x| (h ^ x.to_bits()).wrapping_mul(0x100_0000_01b3));
        let same = |a: &UpperBlocks| a.iter().flatten().zip(m.iter().flatten()).all(|(x, y)| x.to_bits() == y.to_bits());
        let candidates = self.seen.entry(bits).or_default();
        let i = match candidates.iter().find(|&&i| same(&self.distinct[i as usize])) {
            Some(&i) => i,
            None => {
                candidates.push(self.distinct.len() as u32);
                self.distinct.push(*m);
                self.distinct.len() as u32 - 1
            }
        };
        self.index.push(i);
    }

    /// `(distinct matrices, index of each cell's)`.
    fn finish(mut self) -> (Vec<UpperBlocks>, Vec<u32>) {
        self.distinct.shrink_to_fit();
        (self.distinct, self.index)
    }
}

/// Coarse cells condensed per parallel batch (bounds the set-up's transient memory).
const BATCH: usize = 4096;

/// Block `k` of [`UPPER`] of `scale · R B Rᵀ`: the entry-wise arithmetic of
/// [`rotate_upper_portable`] for that block alone (the same bits).
#[inline(always)]
fn rotate_upper_one(r: &[f64; 9], b: &UpperBlocks, k: usize, scale: f64) -> [f64; 9] {
    let mut t = [0.0; 9];
    for p in 0..3 {
        for q in 0..3 {
            t[3 * p + q] = b[3 * p][k] * r[3 * q] + b[3 * p + 1][k] * r[3 * q + 1] + b[3 * p + 2][k] * r[3 * q + 2];
        }
    }
    let mut o = [0.0; 9];
    for p in 0..3 {
        for q in 0..3 {
            o[3 * p + q] = (r[3 * p] * t[q] + r[3 * p + 1] * t[3 + q] + r[3 * p + 2] * t[6 + q]) * scale;
        }
    }
    o
}

/// `B_l = init − c_k Σ_C Π K_C Π` of [`CorotatedLevels::new`], block by block in the
/// level's pattern, each rounded by `round` once summed: the bits of
/// [`assemble_rotated`] with identity rotations in `f64`, without its scratch of every
/// cell's blocks (or a copy of `init`).
fn base_blocks<T: Send>(lv: &CoarseLevel, ck: f64, fixed: &[bool], init: &[[f64; 9]], round: impl Fn([f64; 9]) -> [T; 9] + Sync) -> Vec<[T; 9]> {
    const I: [f64; 9] = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
    init.par_iter()
        .enumerate()
        .with_min_len(512)
        .map(|(e, i0)| {
            let mut acc = *i0;
            for &g in &lv.gather[lv.gather_ptr[e] as usize..lv.gather_ptr[e + 1] as usize] {
                let (c, k) = ((g >> 1) as usize / 36, (g >> 1) as usize % 36);
                let mut b = rotate_upper_one(&I, lv.cell(c), k, -ck);
                if lv.has_fixed[c] {
                    let (a, bb) = UPPER[k];
                    b = masked_block(b, lv.corners[c][a] as usize, lv.corners[c][bb] as usize, fixed);
                }
                if g & 1 == 0 {
                    for m in 0..9 {
                        acc[m] += b[m];
                    }
                } else {
                    for p in 0..3 {
                        for q in 0..3 {
                            acc[3 * p + q] += b[3 * q + p];
                        }
                    }
                }
            }
            round(acc)
        })
        .collect()
}

impl CorotatedLevels {
    /// Condensed cells of every coarse level of `mg` (built for the linear system with
    /// stiffness coefficient `ck`). The fine cells'
    /// stiffness is `cell_weight[c] · k1` (unit blocks `k1`), their weight in the
    /// rotation averages `fill[c]`.
    pub fn new(mg: &Multigrid, hierarchy: &Hierarchy, octree: &Octree, k1: &CellBlocks, cell_weight: &[f64], fill: &[f64], ck: f64) -> Self {
        let nl = mg.ops.levels.len();
        let top = nl - 1;
        let fine_diag = mg.ops.levels[top].diag_blocks.clone();
        let parent_of = |l: usize| -> (Vec<u32>, Vec<[u32; 3]>) {
            // Parent index at level l − 1 and offset in it of every level-l cell.
            octree.levels[l]
                .keys
                .iter()
                .map(|&k| {
                    let c = unpack(k);
                    let p = octree.find(l as u32 - 1, pack(c[0] >> 1, c[1] >> 1, c[2] >> 1)).expect("parent cell is active") as u32;
                    (p, [c[0] & 1, c[1] & 1, c[2] & 1])
                })
                .unzip()
        };
        let mut levels: Vec<Option<CoarseLevel>> = (0..nl).map(|_| None).collect();
        let (fine_parent, _) = if top > 0 { parent_of(top) } else { (vec![0; cell_weight.len()], Vec::new()) };
        for l in (mg.coarsest..top).rev() {
            let child = l + 1;
            let (parent, offset) = parent_of(child);
            let n_cells = octree.levels[l].keys.len();
            let (ptr, kids) = children(&parent, n_cells);
            let child_fixed = &mg.ops.levels[child].fixed;
            let child_corners = &hierarchy.levels[child].cell_corners;
            let child_level = levels[child].as_ref();
            let mut distinct = DistinctCells::default();
            for start in (0..n_cells).step_by(BATCH) {
                let batch: Vec<UpperBlocks> = (start..(start + BATCH).min(n_cells))
                    .into_par_iter()
                    .map(|cc| {
                        let mut out = [[0.0; 9]; 36];
                        for &k in &kids[ptr[cc] as usize..ptr[cc + 1] as usize] {
                            let k = k as usize;
                            let mut kc = match child_level {
                                Some(lv) => full(&from_upper_blocks(lv.cell(k))),
                                None => k1.map(|b| b.map(|x| x * cell_weight[k])),
                            };
                            mask_cell(&mut kc, &child_corners[k], child_fixed);
                            condense_into(&kc, &child_interpolation(offset[k]), &mut out);
                        }
                        to_upper_blocks(&out)
                    })
                    .collect();
                batch.iter().for_each(|m| distinct.push(m));
            }
            let level = &mg.ops.levels[l];
            let a = &level.a;
            let corners = hierarchy.levels[l].cell_corners.clone();
            let blocks: Vec<[u32; 64]> = corners
                .iter()
                .map(|c| std::array::from_fn(|e| a.block_index(c[e / 8] as usize, c[e % 8] as usize).expect("cell pair in the level pattern")))
                .collect();
            let mut colours = vec![Vec::new(); 8];
            for (c, &k) in octree.levels[l].keys.iter().enumerate() {
                let x = unpack(k);
                colours[((x[0] & 1) | ((x[1] & 1) << 1) | ((x[2] & 1) << 2)) as usize].push(c as u32);
            }
            let has_fixed = corners.iter().map(|c| c.iter().any(|&v| (0..3).any(|d| level.fixed[3 * v as usize + d]))).collect();
            let (gather_ptr, gather) = gather_lists(&blocks, &colours, a.vals.len());
            drop(blocks);
            let (cells, cell_matrix) = distinct.finish();
            let mut lv = CoarseLevel { cells, cell_matrix, corners, gather_ptr, gather, has_fixed, parent: Vec::new(), base32: Vec::new(), base64: Vec::new(), diag: Vec::new() };
            // B_l = A_l^lin − c_k Σ_C Π K_C Π, summed in f64, then in the level's precision.
            lv.diag = (0..a.n).map(|i| a.block_index(i, i).expect("diagonal") as u32).collect();
            if l > mg.coarsest && level.a32.is_some() {
                lv.base32 = base_blocks(&lv, ck, &level.fixed, &a.vals, |b| b.map(|x| x as f32));
            } else {
                lv.base64 = base_blocks(&lv, ck, &level.fixed, &a.vals, |b| b);
            }
            levels[l] = Some(lv);
        }
        for l in mg.coarsest + 1..top {
            let (parent, _) = parent_of(l);
            levels[l].as_mut().expect("built").parent = parent;
        }
        let levels = levels.into_iter().map(|lv| lv.map(Arc::new)).collect();
        let n_parents = if top > 0 { octree.levels[top - 1].keys.len() } else { 1 };
        let (fine_kids_ptr, fine_kids) = children(&fine_parent, n_parents);
        Self { levels, fine_kids_ptr, fine_kids, fine_weight: fill.to_vec(), fine_diag, ck }
    }

    /// Bytes held, by part and level: `(name, bytes)` of the condensed cells, their maps,
    /// gather lists and base values, and the fine cells' maps and diagonal.
    pub fn memory_parts(&self) -> Vec<(String, usize)> {
        let mut out = Vec::new();
        for (l, lv) in self.levels.iter().enumerate().rev() {
            let Some(lv) = lv else { continue };
            out.push((format!("corotated {l} condensed cells ({} distinct of {})", lv.cells.len(), lv.cell_matrix.len()), lv.cells.len() * 36 * 72));
            out.push((format!("corotated {l} cell maps"), lv.cell_matrix.len() * (4 + 32 + 1) + lv.diag.len() * 4 + lv.parent.len() * 4));
            out.push((format!("corotated {l} gather lists"), 4 * (lv.gather.len() + lv.gather_ptr.len())));
            out.push((format!("corotated {l} base B_l"), lv.base32.len() * 36 + lv.base64.len() * 72));
        }
        out.push(("corotated fine cells, diagonal".into(), (self.fine_kids_ptr.len() + self.fine_kids.len()) * 4 + self.fine_weight.len() * 8 + self.fine_diag.len() * 72));
        out
    }

    /// Refreshes `mg`'s coarse operators and smoother diagonals for the fine cell rotations
    /// `fine_rot` (row-major). `fine_diag_delta(i)` is `Σ_c w_c (R_c K1_aa R_cᵀ − K1_aa)`
    /// over the cells at node `i` (unscaled, unmasked); `polar` replaces every (row-major)
    /// 3×3 matrix of a slice by its rotation.
    #[cfg(test)]
    pub fn corotate(&self, mg: &mut Multigrid, fine_rot: &[[f64; 9]], fine_diag_delta: &(dyn Fn(usize) -> [f64; 9] + Sync), polar: &(dyn Fn(&mut [[f64; 9]]) + Sync)) {
        rayon::in_place_scope(|scope| self.corotate_in(scope, mg, fine_rot, fine_diag_delta, polar));
        mg.finish_coarsest_refresh();
    }

    /// As [`corotate`](Self::corotate), the coarsest level's assembly and (serial)
    /// refactorisation left to a task of `scope`: the next V-cycle of `mg` waits for it
    /// when it reaches the coarsest level, so the refactorisation overlaps other work.
    ///
    /// Which work depends on what else the refresh has to do. Where the first coarse level
    /// is the coarsest, the factorisation is most of the refresh, so the task starts first
    /// and overlaps the finest diagonal, the CG start and the first V-cycle's descent.
    /// Otherwise the other coarse levels and the finest diagonal are refreshed first on
    /// every thread (they scale with threads), and the task overlaps the CG start and
    /// descent, which gain less from a second thread.
    pub fn corotate_in(&self, scope: &rayon::Scope<'_>, mg: &mut Multigrid, fine_rot: &[[f64; 9]], fine_diag_delta: &(dyn Fn(usize) -> [f64; 9] + Sync), polar: &(dyn Fn(&mut [[f64; 9]]) + Sync)) {
        let nl = mg.ops.levels.len();
        let top = nl - 1;
        // (Every coarse value is rewritten below: point rows put there are gone.)
        mg.forget_coarse_rows();
        if top == mg.coarsest {
            // One level, solved directly (tiny bodies): nothing to rotate.
            return;
        }
        let ck = self.ck;
        // Rotation sums, fine to coarse, each over the children in increasing order (the
        // bits do not depend on the thread count); the finest one in parallel over the
        // parents.
        let mut sums: Vec<Vec<[f64; 9]>> = (0..nl).map(|l| if l + 1 == top { Vec::new() } else { vec![[0.0; 9]; self.levels[l].as_ref().map_or(0, |lv| lv.cell_matrix.len())] }).collect();
        sums[top - 1] = (0..self.fine_kids_ptr.len() - 1)
            .into_par_iter()
            .with_min_len(64)
            .map(|p| {
                let mut s = [0.0; 9];
                for &c in &self.fine_kids[self.fine_kids_ptr[p] as usize..self.fine_kids_ptr[p + 1] as usize] {
                    let (r, w) = (&fine_rot[c as usize], self.fine_weight[c as usize]);
                    for m in 0..9 {
                        s[m] += w * r[m];
                    }
                }
                s
            })
            .collect();
        for l in (mg.coarsest + 1..top).rev() {
            let (lo, hi) = sums.split_at_mut(l);
            for (c, s) in hi[0].iter().enumerate() {
                let d = &mut lo[l - 1][self.levels[l].as_ref().expect("built").parent[c] as usize];
                for m in 0..9 {
                    d[m] += s[m];
                }
            }
        }
        let coarsest = mg.coarsest;
        for l in coarsest..top {
            sums[l].par_chunks_mut(64).for_each(|c| polar(c));
        }
        let mut rot = sums;
        let coarsest_first = coarsest + 1 == top;
        if coarsest_first {
            self.spawn_coarsest_refresh(scope, mg, std::mem::take(&mut rot[coarsest]));
        }
        let (mid, fine) = mg.ops.levels[coarsest + 1..].split_at_mut(nl - coarsest - 2);
        for (k, level) in mid.iter_mut().enumerate() {
            let l = coarsest + 1 + k;
            let lv = self.levels[l].as_ref().expect("built");
            // (The inverse diagonal in place: no fresh array per refresh.)
            let inv = &mut level.smoother.inv_diag;
            if let Some(a32) = level.a32.as_mut().filter(|_| !lv.base32.is_empty()) {
                assemble_rotated(lv, &rot[l], ck, &level.fixed, &lv.base32, &mut a32.vals);
                let vals = &a32.vals;
                inv.par_iter_mut().enumerate().with_min_len(256).for_each(|(i, d)| *d = invert3(&vals[lv.diag[i] as usize].map(|x| x as f64)));
            } else {
                assemble_rotated(lv, &rot[l], ck, &level.fixed, &lv.base64, &mut level.a.vals);
                let vals = &level.a.vals;
                inv.par_iter_mut().enumerate().with_min_len(256).for_each(|(i, d)| *d = invert3(&vals[lv.diag[i] as usize]));
            }
        }
        let fine = &mut fine[0];
        let fixed = &fine.fixed;
        let lin = &self.fine_diag;
        // (One pass: each node's rotated change is computed where it is used.)
        fine.smoother.inv_diag.par_iter_mut().enumerate().with_min_len(256).for_each(|(i, inv)| {
            let d = fine_diag_delta(i);
            // (Masked only at nodes with a fixed DOF: the same bits.)
            let d = if fixed[3 * i] || fixed[3 * i + 1] || fixed[3 * i + 2] { masked_block(d, i, i, fixed) } else { d };
            let mut b = lin[i];
            for m in 0..9 {
                b[m] += ck * d[m];
            }
            *inv = invert3(&b);
        });
        if !coarsest_first {
            self.spawn_coarsest_refresh(scope, mg, std::mem::take(&mut rot[coarsest]));
        }
    }

    /// Moves the coarsest level out of `mg` into a task of `scope` that rotates its cells
    /// by `rot` and refactorises it (see [`Multigrid::begin_coarsest_refresh`]).
    fn spawn_coarsest_refresh(&self, scope: &rayon::Scope<'_>, mg: &mut Multigrid, rot: Vec<[f64; 9]>) {
        let ck = self.ck;
        let coarsest = mg.coarsest;
        let slot: CoarsestSlot = Default::default();
        let mut job = mg.begin_coarsest_refresh(slot.clone());
        let lv = self.levels[coarsest].clone().expect("built");
        let fixed = mg.ops.levels[coarsest].fixed.clone();
        scope.spawn(move |_| {
            let done = std::panic::catch_unwind(std::panic::AssertUnwindSafe(move || {
                let a = &mut job.a;
                assemble_rotated(&lv, &rot, ck, &fixed, &lv.base64, &mut a.vals);
                let diagonal = if job.shift != 0.0 { diagonal_blocks(a) } else { Vec::new() };
                if job.solver.refactor_values(|k| coarsest_triplet_value(a, job.shift, &diagonal, k)).is_err() {
                    (job.solver, job.shift) = coarsest_solver(a, &fixed);
                }
                job
            }));
            *slot.lock().unwrap_or_else(|e| e.into_inner()) = Some(done);
        });
    }
}
