//! Point rows `Σ_p H_pᵀ S_p H_p` (a contact solve's, see [`crate::contact::solver`]) on the
//! coarse levels of a built [`Multigrid`], as the Galerkin products of the finest level's.
//!
//! A point's tie `H_p` (weights `w_i` on the finest nodes) is carried down by the
//! prolongations, `h_a = Σ_i w_i (P_l)_{ia}` per level, so the coarse term is
//! `Σ_p h_pᵀ h_p ⊗ S_p`: a rank-3 block on the corners of the coarse cell holding the
//! point (a fine cell's nodes interpolate from their parent cell's corners only, so the
//! coarse pattern already has every block). Nodes with a fixed DOF are left out on every
//! level (their rows stay decoupled): the term stays positive semi-definite, so every
//! level stays positive definite and the V-cycle a valid preconditioner.
//!
//! The smoother's block diagonal of a coarse level takes the term's diagonal in the
//! absolute row-sum form `|h_a| Σ_b |h_b| S_p` instead of `h_a² S_p`: against its own
//! diagonal `h_a² S_p`, a point spread over `k` corners has a `D⁻¹`-scaled eigenvalue up to
//! `k` (8), above the Chebyshev interval built for the elastic level, where the smoother
//! would amplify instead of damp; against the row sums the term's scaled spectrum lies in
//! `[0, 1]` (Gershgorin), so that of level + term stays below `max(λ_max(D⁻¹A), 1)`,
//! inside the interval (whose upper end is `1.1 λ_max ≥ 1.1`: the mean eigenvalue of
//! `D⁻¹A` is 1). The interval itself is kept.
//!
//! Why: without them, each coarse correction is that of the body without the contact
//! rows, which the stiff rows then undo, and CG spends iterations on the difference.
//! The values replaced are kept and put back by the next call (or dropped by a corotated
//! refresh, which rewrites every level's values): the coarsest factor is refactorised
//! once per change of the rows.

use super::smoother::invert3;
use super::{coarsest_solver, coarsest_triplet_value, diagonal_blocks, Multigrid};
use crate::hierarchy::Levels;

/// One point row on the finest level: tie entries `(node, weight)` and the row-major
/// symmetric 3×3 `S`.
pub type PointRow<'a> = (&'a [(u32, f64)], [f64; 9]);

/// What [`Multigrid::set_coarse_rows`] replaced, to put back.
#[derive(Default)]
pub(super) struct CoarseRows {
    /// (level, block, old value) of the blocks changed, f32 levels and f64 levels apart.
    blocks32: Vec<(u32, u32, [f32; 9])>,
    blocks64: Vec<(u32, u32, [f64; 9])>,
    /// (level, node, old inverse diagonal block).
    inv: Vec<(u32, u32, [f64; 9])>,
    /// The rows in place (their ties' entries and `S`), to skip an unchanged update.
    rows: Vec<(Vec<(u32, f64)>, [f64; 9])>,
}

fn block_index(row_ptr: &[u32], cols: &[u32], i: usize, j: usize) -> Option<usize> {
    let (a, b) = (row_ptr[i] as usize, row_ptr[i + 1] as usize);
    cols[a..b].binary_search(&(j as u32)).ok().map(|k| a + k)
}

impl Multigrid {
    /// Puts the rows `rows` (their `ρ s²` included) on every coarse level, replacing those
    /// of the last call; an empty `rows` restores the levels as built (or as last
    /// refreshed). The coarsest level is refactorised where it changed.
    pub fn set_coarse_rows(&mut self, levels: &dyn Levels, rows: &[PointRow<'_>]) {
        let same = self.coarse_rows.as_ref().map_or(rows.is_empty(), |c| c.rows.len() == rows.len() && c.rows.iter().zip(rows).all(|(a, b)| a.0 == b.0 && a.1 == b.1));
        if same {
            return;
        }
        self.finish_coarsest_refresh();
        let mut coarsest_changed = false;
        if let Some(old) = self.coarse_rows.take() {
            for &(l, e, v) in &old.blocks32 {
                self.ops.levels[l as usize].a32.as_mut().expect("an f32 level").vals[e as usize] = v;
            }
            for &(l, e, v) in &old.blocks64 {
                coarsest_changed |= l as usize == self.coarsest;
                self.ops.levels[l as usize].a.vals[e as usize] = v;
            }
            for &(l, i, v) in &old.inv {
                self.ops.levels[l as usize].smoother.inv_diag[i as usize] = v;
            }
        }
        if !rows.is_empty() {
            coarsest_changed |= self.add_coarse_rows(levels, rows);
        }
        if coarsest_changed {
            let c = self.coarsest;
            let lv = &self.ops.levels[c];
            let diagonal = if self.coarse_shift != 0.0 { diagonal_blocks(&lv.a) } else { Vec::new() };
            let solver = self.coarse.as_mut().expect("coarsest factor present");
            let shift = self.coarse_shift;
            if solver.refactor_values(|k| coarsest_triplet_value(&lv.a, shift, &diagonal, k)).is_err() {
                let (s, shift) = coarsest_solver(&lv.a, &lv.fixed);
                self.coarse = Some(s);
                self.coarse_shift = shift;
            }
        }
    }

    /// Forgets the replaced values without putting them back (the levels' values were
    /// rewritten: a corotated refresh).
    pub(crate) fn forget_coarse_rows(&mut self) {
        self.coarse_rows = None;
    }

    /// Adds the rows to the coarse levels, saving what it replaces; returns whether the
    /// coarsest level changed.
    fn add_coarse_rows(&mut self, levels: &dyn Levels, rows: &[PointRow<'_>]) -> bool {
        let top = self.ops.levels.len() - 1;
        let mut saved = CoarseRows { rows: rows.iter().map(|(t, s)| (t.to_vec(), *s)).collect(), ..Default::default() };
        let mut ties: Vec<Vec<(u32, f64)>> = rows.iter().map(|(t, _)| t.to_vec()).collect();
        let mut touched_coarsest = false;
        for l in (self.coarsest..top).rev() {
            // Ties one level down, without the nodes that have a fixed DOF.
            let p = levels.prolongation(l + 1);
            let fine_fixed = &self.ops.levels[l + 1].fixed;
            let fixed = &self.ops.levels[l].fixed;
            let has_fixed = |f: &[bool], i: usize| f[3 * i] || f[3 * i + 1] || f[3 * i + 2];
            for t in ties.iter_mut() {
                let mut c: Vec<(u32, f64)> = Vec::with_capacity(8);
                for &(i, w) in t.iter() {
                    if has_fixed(fine_fixed, i as usize) {
                        continue;
                    }
                    let (a, b) = (p.ptr[i as usize] as usize, p.ptr[i as usize + 1] as usize);
                    for e in a..b {
                        let (j, pw) = (p.idx[e], p.w[e]);
                        match c.iter_mut().find(|x| x.0 == j) {
                            Some(x) => x.1 += w * pw,
                            None => c.push((j, w * pw)),
                        }
                    }
                }
                c.retain(|&(j, w)| w != 0.0 && !has_fixed(fixed, j as usize));
                c.sort_by_key(|x| x.0);
                *t = c;
            }
            // The blocks h_a h_b S, and the row sums |h_a| Σ_b |h_b| S for the smoother.
            let mut diag_extra: Vec<(u32, [f64; 9])> = Vec::new();
            let level = &mut self.ops.levels[l];
            let mut touched: Vec<u32> = Vec::new();
            for (t, (_, s)) in ties.iter().zip(rows) {
                let sum: f64 = t.iter().map(|x| x.1.abs()).sum();
                for &(a, wa) in t {
                    touched.push(a);
                    diag_extra.push((a, s.map(|v| wa.abs() * sum * v)));
                    for &(b, wb) in t {
                        let add: [f64; 9] = s.map(|v| wa * wb * v);
                        match level.a32.as_mut() {
                            Some(a32) => {
                                if let Some(e) = block_index(&a32.row_ptr, &a32.cols, a as usize, b as usize) {
                                    saved.blocks32.push((l as u32, e as u32, a32.vals[e]));
                                    for k in 0..9 {
                                        a32.vals[e][k] += add[k] as f32;
                                    }
                                }
                            }
                            None => {
                                let m = &mut level.a;
                                if let Some(e) = block_index(&m.row_ptr, &m.cols, a as usize, b as usize) {
                                    saved.blocks64.push((l as u32, e as u32, m.vals[e]));
                                    touched_coarsest |= l == self.coarsest;
                                    for k in 0..9 {
                                        m.vals[e][k] += add[k];
                                    }
                                }
                            }
                        }
                    }
                }
            }
            if l == self.coarsest {
                continue;
            }
            // The smoother's inverse diagonal at the touched nodes: the level's (new)
            // diagonal block with the term's own diagonal replaced by its row sums.
            touched.sort_unstable();
            touched.dedup();
            diag_extra.sort_by_key(|x| x.0);
            let mut k = 0;
            for &i in &touched {
                let mut extra = [0.0; 9];
                let mut own = [0.0; 9];
                while k < diag_extra.len() && diag_extra[k].0 == i {
                    (0..9).for_each(|m| extra[m] += diag_extra[k].1[m]);
                    k += 1;
                }
                for (t, (_, s)) in ties.iter().zip(rows) {
                    if let Some(&(_, w)) = t.iter().find(|x| x.0 == i) {
                        (0..9).for_each(|m| own[m] += w * w * s[m]);
                    }
                }
                let d: [f64; 9] = match level.a32.as_ref() {
                    Some(a32) => a32.vals[block_index(&a32.row_ptr, &a32.cols, i as usize, i as usize).expect("diagonal block")].map(|x| x as f64),
                    None => level.a.vals[block_index(&level.a.row_ptr, &level.a.cols, i as usize, i as usize).expect("diagonal block")],
                };
                let inv = &mut level.smoother.inv_diag[i as usize];
                saved.inv.push((l as u32, i, *inv));
                *inv = invert3(&std::array::from_fn(|m| d[m] - own[m] + extra[m]));
            }
        }
        // (Restored in reverse order of saving: a block saved twice gets its first value.)
        saved.blocks32.reverse();
        saved.blocks64.reverse();
        saved.inv.reverse();
        self.coarse_rows = Some(saved);
        touched_coarsest
    }
}
