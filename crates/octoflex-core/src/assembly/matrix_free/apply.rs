//! Application of a [`MatrixFreeOperator`]: the two phases of slabs, the plain, combined and
//! rotated products, the corotational force and the subset application.

use super::kernels::{run_tile, Rot, SharedMut};
use super::{CellSubset, Mat24, MatrixFreeOperator, Slab};
use rayon::prelude::*;

impl MatrixFreeOperator {
    /// `y = K x` (both of length `3 n`).
    pub fn apply(&self, x: &[f64], y: &mut [f64]) {
        self.apply_combined(1.0, 0.0, x, y);
    }

    /// `y = (a K + b M) x` (both of length `3 n`).
    pub fn apply_combined(&self, a: f64, b: f64, x: &[f64], y: &mut [f64]) {
        self.apply_impl(a, b, None, false, x, y)
    }

    /// Corotational `y = (a R K Rᵀ + b M) x = Σ_c R_c (w_c E (R_cᵀ x_c))` with one rotation
    /// per body cell (`rotations[c]`, row-major, indexed like [`Body::cell_nodes`](crate::Body::cell_nodes)).
    /// `M` commutes with the block rotation (it is `m ⊗ I₃`), so the same `E = a K1 + b ρh² M1`
    /// serves: the cost is the linear one plus two 3×3 products per node of each cell.
    pub fn apply_rotated(&self, a: f64, b: f64, rotations: &[[f64; 9]], x: &[f64], y: &mut [f64]) {
        assert!(rotations.len() >= self.cells(), "one rotation per cell of the discretization");
        self.apply_impl(a, b, Some(rotations), false, x, y)
    }

    /// The corotational elastic force at the displacement `u` (length `3 n`) for the cell
    /// rotations `rotations` (as in [`apply_rotated`](Self::apply_rotated)):
    ///
    /// ```text
    /// f = Σ_c w_c R_c K1 (R_cᵀ (X_c + u_c) − X_c),    X_c the cell's rest corners,
    /// ```
    ///
    /// the element force of [`crate::fem::corotational::element_with_rotation`]. `K1`
    /// annihilates translations, so the rest corners are taken relative to the cell's first
    /// corner (`h` times the corner's lattice offset): the cell-frame values are
    /// `R_cᵀ u_c + (R_cᵀ − I) X_c`, formed in the gather, and the rest of the application is
    /// [`apply_rotated`](Self::apply_rotated)'s (the same kernel, no per-cell force array).
    /// Rounding: a rigid motion's force is zero to `ε |K| |u|` (`ε |K| h` for the element
    /// path, which subtracts the first corner's displacement first).
    pub fn corotational_force(&self, rotations: &[[f64; 9]], u: &[f64], f: &mut [f64]) {
        assert!(rotations.len() >= self.cells(), "one rotation per cell of the discretization");
        self.apply_impl(1.0, 0.0, Some(rotations), true, u, f)
    }

    /// The cells with a node `i` where `nodes[i]` (one flag per node), in processing order
    /// and in the operator's slabs: the cells
    /// [`apply_rotated_subset`](Self::apply_rotated_subset) needs for those nodes' rows.
    pub fn subset_touching(&self, nodes: &[bool]) -> CellSubset {
        assert_eq!(nodes.len(), self.n, "one flag per node");
        let keep = |k: usize| self.dofs[k].iter().any(|&o| nodes[o as usize / 3]);
        let mut out = CellSubset::default();
        for phase in 0..2 {
            for slab in &self.slabs[self.phase_ptr[phase]..self.phase_ptr[phase + 1]] {
                let start = out.dofs.len() as u32;
                for k in (slab.cells.0 as usize..slab.cells.1 as usize).filter(|&k| keep(k)) {
                    out.dofs.push(self.dofs[k]);
                    out.weights.push(self.weights[k]);
                    out.cell_ids.push(self.cell_ids[k]);
                }
                if out.dofs.len() as u32 > start {
                    out.slabs.push((start, out.dofs.len() as u32));
                }
            }
            out.phase_ptr[phase + 1] = out.slabs.len();
        }
        out
    }

    /// [`apply_rotated`](Self::apply_rotated) summed over the cells of `cells` only: sets
    /// `y` on their nodes (exact on every node all of whose cells are in the subset, a
    /// partial sum on the others) and leaves the rest of `y` as it was. The same kernel, so
    /// the same products per cell, and the operator's slabs (in parallel above
    /// [`MatrixFreeParams::sequential_below_cells`](super::MatrixFreeParams::sequential_below_cells) cells), so the same order of the sums
    /// with any number of threads.
    pub fn apply_rotated_subset(&self, cells: &CellSubset, a: f64, b: f64, rotations: &[[f64; 9]], x: &[f64], y: &mut [f64]) {
        assert_eq!(x.len(), 3 * self.n, "x must have 3 entries per node");
        assert_eq!(y.len(), 3 * self.n, "y must have 3 entries per node");
        assert!(rotations.len() >= self.cells(), "one rotation per cell of the discretization");
        let (e, e_soa) = self.cell_matrices(a, b, true);
        for d in &cells.dofs {
            for &o in d {
                y[o as usize..o as usize + 3].fill(0.0);
            }
        }
        let out = SharedMut(y.as_mut_ptr());
        let (e, e_soa): (&Mat24, &Mat24) = (&e, &e_soa);
        let run_slab = |&(s, t): &(u32, u32)| {
            let (s, t) = (s as usize, t as usize);
            let rot = Rot { ids: &cells.cell_ids[s..t], r: rotations, rest: None, e_soa };
            // SAFETY: the subset's offsets are the operator's (each + 2 < 3 n = x.len() =
            // y.len()); its slabs of one phase are parts of the operator's, which share no
            // node; `y` outlives the loop; `run_tile` runs only supported kernels.
            unsafe { run_tile(self.kernel, e, &cells.dofs[s..t], &cells.weights[s..t], Some(rot), x, out) }
        };
        self.run_phases(cells.cells(), &cells.slabs, &cells.phase_ptr, run_slab);
    }

    /// Runs `run` on every slab, phase by phase (`slabs[phase_ptr[p]..phase_ptr[p + 1]]`
    /// in phase `p`), the slabs of a phase in parallel, or all on the calling thread below
    /// `sequential_below_cells` cells (`cells`) or in a one-thread pool.
    fn run_phases<S: Sync>(&self, cells: usize, slabs: &[S], phase_ptr: &[usize; 3], run: impl Fn(&S) + Sync) {
        if cells < self.sequential_below_cells || rayon::current_num_threads() == 1 {
            slabs.iter().for_each(run);
            return;
        }
        // One entry into the pool per application (a caller outside the pool, e.g. Python,
        // would otherwise pay a cold injection per phase), then one fork/join per phase.
        rayon::scope(|_| {
            for phase in 0..2 {
                slabs[phase_ptr[phase]..phase_ptr[phase + 1]].par_iter().with_max_len(1).for_each(&run);
            }
        });
    }

    /// `E = a K1 + b ρh² M1` by columns, and (`rotated`) with its rows component-major.
    fn cell_matrices(&self, a: f64, b: f64, rotated: bool) -> (Box<Mat24>, Box<Mat24>) {
        let mut e: Box<Mat24> = Box::new([[0.0; 24]; 24]);
        for j in 0..24 {
            for i in 0..24 {
                e[j][i] = a * self.k1[j][i] + b * self.m1[j][i];
            }
        }
        let mut e_soa: Box<Mat24> = Box::new([[0.0; 24]; 24]);
        if rotated {
            for j in 0..24 {
                for i in 0..24 {
                    e_soa[j][8 * (i % 3) + i / 3] = e[j][i];
                }
            }
        }
        (e, e_soa)
    }

    /// `rest`: add the rest-shape term of [`corotational_force`](Self::corotational_force).
    fn apply_impl(&self, a: f64, b: f64, rotations: Option<&[[f64; 9]]>, rest: bool, x: &[f64], y: &mut [f64]) {
        assert_eq!(x.len(), 3 * self.n, "x must have 3 entries per node");
        assert_eq!(y.len(), 3 * self.n, "y must have 3 entries per node");
        let (e, e_soa) = self.cell_matrices(a, b, rotations.is_some());
        let out = SharedMut(y.as_mut_ptr());
        let (e, e_soa): (&Mat24, &Mat24) = (&e, &e_soa);
        let run_slab = |slab: &Slab| {
            let (s, t) = (slab.cells.0 as usize, slab.cells.1 as usize);
            // SAFETY: the runs are in bounds (they partition 0..3n); the slabs of one phase
            // share no node and clear only nodes no slab of that phase touches but them (see
            // the module docs); every DOF offset is < 3 n; `y` outlives the loop.
            unsafe {
                for &(a, b) in &self.zero_runs[slab.zero_runs.0 as usize..slab.zero_runs.1 as usize] {
                    std::ptr::write_bytes(out.0.add(a as usize), 0, (b - a) as usize);
                }
                let rest = rest.then_some(self.cell_size);
                let rot = rotations.map(|r| Rot { ids: &self.cell_ids[s..t], r, rest, e_soa });
                run_tile(self.kernel, e, &self.dofs[s..t], &self.weights[s..t], rot, x, out);
            }
        };
        self.run_phases(self.cells(), &self.slabs, &self.phase_ptr, run_slab);
    }
}
