//! The finest level of the multigrid from its cells, without the assembled fine matrix.
//!
//! The uniform fine system is `A = Σ_c w_c E` (`E = c_k K1 + c_m ρ h² M1`, `w_c = fill_c h`)
//! plus the springs `c_s k w wᵀ ⊗ I₃`. A V-cycle whose finest level is applied matrix-free
//! needs of it only the masked diagonal blocks (the smoother, the fixed rows) and the first
//! coarse operator `P̃ᵀ A P̃`. A fine cell's corners interpolate from its parent cell's
//! corners only, so that product is a sum over the coarse cells of the condensed matrices
//! `Σ_{c child of C} P_cᵀ Π E_c Π P_c` (the corotated levels' construction,
//! [`super::CorotatedLevels`]), and the springs' `(P̃ᵀ w)(P̃ᵀ w)ᵀ` per component. Nothing of
//! the size of the fine matrix is formed: the set-up's peak memory follows the coarse level.

use super::corotated::{child_interpolation, condense_into, full, mask_cell, CellBlocks, UPPER};
use super::{coarse_mask, galerkin_product, masked_level_matrix, Level, LevelOperators, MultigridParams, OperatorFn};
use crate::assembly::BlockSparseMatrix;
use crate::geometry::lattice::{pack, unpack};
use crate::geometry::octree::Octree;
use crate::hierarchy::{Hierarchy, Levels};
use rayon::prelude::*;

/// The uniform fine system by cells (see the module docs).
pub struct FineCells<'a> {
    pub hierarchy: &'a Hierarchy,
    pub octree: &'a Octree,
    /// `E = c_k K1 + c_m ρ h² M1` as 64 row-major blocks.
    pub cell_matrix: CellBlocks,
    /// `w_c` of every fine cell.
    pub weights: std::borrow::Cow<'a, [f64]>,
    /// Springs: the fine nodes and weights of each, and `c_s k`.
    pub springs: Vec<(Vec<(u32, f64)>, f64)>,
    /// Fixed DOFs of the fine level.
    pub fixed: &'a [bool],
}

/// Coarse cells condensed per parallel batch (bounds the transient memory).
const BATCH: usize = 4096;

impl FineCells<'_> {
    /// The diagonal blocks of `A` (before masking).
    fn diagonal_blocks(&self) -> Vec<[f64; 9]> {
        let fine = self.hierarchy.fine();
        let mut d = vec![[0.0; 9]; fine.keys.len()];
        for (c, corners) in fine.cell_corners.iter().enumerate() {
            for a in 0..8 {
                let blk = &self.cell_matrix[9 * a];
                let dst = &mut d[corners[a] as usize];
                for m in 0..9 {
                    dst[m] += self.weights[c] * blk[m];
                }
            }
        }
        for (tie, k) in &self.springs {
            for &(i, w) in tie {
                let dst = &mut d[i as usize];
                for c in 0..3 {
                    dst[4 * c] += k * w * w;
                }
            }
        }
        d
    }
}

impl LevelOperators {
    /// Every level of the uniform hierarchy from the fine system's cells (see the module
    /// docs); `fine_apply` (`q = A p`, unmasked) runs the finest level's power iteration and
    /// is what the V-cycle must apply there ([`super::Multigrid::with_fine`]).
    pub fn from_fine_cells(sys: &FineCells<'_>, params: &MultigridParams, fine_apply: OperatorFn<'_>) -> Self {
        let h = sys.hierarchy;
        let nl = h.count();
        let top = nl - 1;
        let n = h.nodes(top);
        // The masked diagonal and the fixed set, as `masked_level_matrix` makes them.
        let mut blocks = sys.diagonal_blocks();
        let dmax = blocks.iter().flat_map(|b| [b[0], b[4], b[8]]).fold(0.0f64, |m, x| m.max(x.abs()));
        let mut fixed = sys.fixed.to_vec();
        for (i, b) in blocks.iter().enumerate() {
            for c in 0..3 {
                if b[4 * c] <= 1e-14 * dmax {
                    fixed[3 * i + c] = true;
                }
            }
        }
        for (i, b) in blocks.iter_mut().enumerate() {
            for p in 0..3 {
                for q in 0..3 {
                    if fixed[3 * i + p] || fixed[3 * i + q] {
                        if p == q {
                            if b[4 * p] <= 1e-14 * dmax {
                                b[4 * p] = dmax.max(1.0);
                            }
                        } else {
                            b[3 * p + q] = 0.0;
                        }
                    }
                }
            }
        }
        let empty = BlockSparseMatrix { n, row_ptr: vec![0; n + 1], cols: Vec::new(), vals: Vec::new() };
        let finest = Level::with_diagonal(empty, blocks, fixed, params, Some(fine_apply));
        let mut levels: Vec<Option<Level>> = (0..nl).map(|_| None).collect();
        if top > 0 {
            let coarse = first_coarse(sys, &finest.fixed);
            let (a, cf) = masked_level_matrix(coarse, coarse_mask(h, top, &finest.fixed));
            levels[top - 1] = Some(Level::new(a, cf, params, None));
            for l in (1..top).rev() {
                let fine_level = levels[l].as_ref().expect("built");
                let coarse_fixed = coarse_mask(h, l, &fine_level.fixed);
                let (a, fixed) = galerkin_product(h, l, &fine_level.a, &fine_level.fixed, coarse_fixed);
                levels[l - 1] = Some(Level::new(a, fixed, params, None));
            }
        }
        levels[top] = Some(finest);
        Self { levels: levels.into_iter().map(|l| l.expect("built")).collect() }
    }
}

/// `P̃ᵀ A P̃` on the next coarser level (before its own masking), `fixed` the fine level's.
fn first_coarse(sys: &FineCells<'_>, fixed: &[bool]) -> BlockSparseMatrix {
    let h = sys.hierarchy;
    let top = h.count() - 1;
    let octree = sys.octree;
    let coarse_corners = &h.levels[top - 1].cell_corners;
    let fine_corners = &h.levels[top].cell_corners;
    let (mut a, cell_blocks) = BlockSparseMatrix::from_cells(h.nodes(top - 1), coarse_corners);
    // Children of every coarse cell, with their offsets in it.
    let fine_keys = &octree.levels[top].keys;
    let mut kids: Vec<Vec<(u32, [u32; 3])>> = vec![Vec::new(); coarse_corners.len()];
    for (c, &k) in fine_keys.iter().enumerate() {
        let x = unpack(k);
        let parent = octree.find(top as u32 - 1, pack(x[0] >> 1, x[1] >> 1, x[2] >> 1)).expect("parent cell is active");
        kids[parent].push((c as u32, [x[0] & 1, x[1] & 1, x[2] & 1]));
    }
    let mut start = 0;
    while start < coarse_corners.len() {
        let end = (start + BATCH).min(coarse_corners.len());
        let condensed: Vec<[[f64; 9]; 36]> = (start..end)
            .into_par_iter()
            .map(|cc| {
                let mut out = [[0.0; 9]; 36];
                for &(k, offset) in &kids[cc] {
                    let w = sys.weights[k as usize];
                    let mut e: CellBlocks = sys.cell_matrix.map(|b| b.map(|x| x * w));
                    mask_cell(&mut e, &fine_corners[k as usize], fixed);
                    condense_into(&e, &child_interpolation(offset), &mut out);
                }
                out
            })
            .collect();
        for (k, upper) in condensed.iter().enumerate() {
            let blocks = &cell_blocks[start + k];
            let full = full(upper);
            for (e, b) in blocks.iter().enumerate() {
                let dst = &mut a.vals[*b as usize];
                for m in 0..9 {
                    dst[m] += full[e][m];
                }
            }
        }
        start = end;
    }
    let _ = UPPER;
    // Springs, per component: q_c = P̃ᵀ (w masked by the fine fixed DOFs of component c).
    let prolong = h.prolongation(top);
    for (tie, k) in &sys.springs {
        let mut q: Vec<(u32, [f64; 3])> = Vec::new();
        for &(i, w) in tie {
            for (p, wp) in prolong.row(i as usize) {
                let v: [f64; 3] = std::array::from_fn(|c| if fixed[3 * i as usize + c] { 0.0 } else { w * wp });
                match q.iter_mut().find(|e| e.0 == p) {
                    Some(e) => (0..3).for_each(|c| e.1[c] += v[c]),
                    None => q.push((p, v)),
                }
            }
        }
        for &(p, vp) in &q {
            for &(r, vr) in &q {
                let e = a.block_index(p as usize, r as usize).expect("a spring's coarse nodes share a cell") as usize;
                for c in 0..3 {
                    a.vals[e][4 * c] += k * vp[c] * vr[c];
                }
            }
        }
    }
    a
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fem::hex8::{unit_mass, unit_stiffness};

    /// The levels built from the fine cells equal the ones built from the assembled fine
    /// system (fixed DOFs, one-axis constraints, partial fills, mass and springs): the
    /// finest masked diagonal and fixed set exactly, every coarse operator to round-off.
    #[test]
    fn levels_from_cells_equal_the_assembled_galerkin_levels() {
        let (body, mut sim) = crate::test_scenes::constrained_half_filled_box();
        sim.add_spring([0.8, 0.3, 0.3], [0.9, 0.3, 0.4], 700.0).unwrap();
        sim.add_spring([0.55, 0.5, 0.2], [0.5, 0.5, 0.2], 300.0).unwrap();
        let (cm, ck, cs) = (1.3, 2e-4, 1e-4);
        let a = sim.system_matrix(cm, ck, cs);
        let fixed = sim.constraints().fixed.clone();
        let params = MultigridParams { coarse_max_dofs: 30, ..Default::default() };
        let apply = |p: &[f64], q: &mut [f64]| a.apply(p, q);
        let want = LevelOperators::new_with(&body.hierarchy, a.clone(), &fixed, &params, Some(&apply));
        let l = body.max_level();
        let h = body.cell_size(l);
        let (lambda, mu) = sim.material().lame();
        let (k1, m1) = (unit_stiffness(lambda, mu), unit_mass());
        let ms = sim.material().density * h * h;
        let cell_matrix: CellBlocks = std::array::from_fn(|e| std::array::from_fn(|m| {
            let (i, j) = (3 * (e / 8) + m / 3, 3 * (e % 8) + m % 3);
            ck * k1[(i, j)] + cm * ms * m1[(i, j)]
        }));
        let weights: Vec<f64> = body.octree.levels[l as usize].fill.iter().map(|f| f * h).collect();
        let springs = vec![
            (sim.tie_point([0.8, 0.3, 0.3]).unwrap().entries, cs * 700.0),
            (sim.tie_point([0.55, 0.5, 0.2]).unwrap().entries, cs * 300.0),
        ];
        let sys = FineCells { hierarchy: &body.hierarchy, octree: &body.octree, cell_matrix, weights: std::borrow::Cow::Owned(weights), springs, fixed: &fixed };
        let got = LevelOperators::from_fine_cells(&sys, &params, &apply);
        assert_eq!(got.levels.len(), want.levels.len());
        let top = want.levels.len() - 1;
        assert_eq!(got.levels[top].fixed, want.levels[top].fixed);
        for (g, w) in got.levels[top].diag_blocks.iter().zip(&want.levels[top].diag_blocks) {
            for m in 0..9 {
                assert!((g[m] - w[m]).abs() <= 1e-12 * w[0].abs().max(1.0), "finest diagonal {g:?} vs {w:?}");
            }
        }
        for l in 0..top {
            let (g, w) = (&got.levels[l], &want.levels[l]);
            assert_eq!(g.fixed, w.fixed, "level {l} fixed set");
            assert_eq!((g.a.row_ptr.clone(), g.a.cols.clone()), (w.a.row_ptr.clone(), w.a.cols.clone()), "level {l} pattern");
            let scale = w.a.vals.iter().flatten().fold(0.0f64, |s, x| s.max(x.abs()));
            let err = g.a.vals.iter().flatten().zip(w.a.vals.iter().flatten()).fold(0.0f64, |s, (x, y)| s.max((x - y).abs()));
            assert!(err <= 1e-12 * scale, "level {l}: {err:e} of {scale:e}");
        }
    }
}
