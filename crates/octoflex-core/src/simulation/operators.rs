//! The operators of a [`Simulation`] and the preconditioned CG on them.
//!
//! Every CG iteration applies `c_m M + c_k K + c_s K_s` matrix-free ([`LeafOperator`];
//! `K` is the tangent of the current linearisation for a nonlinear law, `K_s` the
//! springs'). The multilevel preconditioners are built from the assembled system once per
//! operator (the linear law between edits) and cached; the corotated multigrid levels
//! follow each linearisation's rotations.

use super::error::SimulationError;
use super::info::StepPhases;
use super::nonlinear::{Law, Linearization, TangentPreconditioner};
use super::preconditioners::{Basis, BlockJacobi, HierarchicalPreconditioner};
use super::simulation::Simulation;
use crate::assembly::{BlockSparseMatrix, CellSubset};
use crate::fem::corotational;
use crate::fem::hex8::unit_stiffness;
use crate::solver::cg::{pcg_from, CgInfo, CgParams, Identity, Preconditioner, StartProducts};
use crate::solver::multigrid::{Bpx, CellBlocks, CorotatedLevels, FineCells, LevelOperators, LocalSmoothing, Multigrid};
use crate::solver::warm_start::SolutionHistory;
use std::time::Instant;

/// A multilevel preconditioner built for one system matrix.
pub(crate) struct MultilevelCache {
    pub(super) key: (u64, u64, u64, u64, Basis),
    pub(super) pre: MultilevelPre,
    /// `TangentPreconditioner::Corotated`: the condensed coarse cells, and the
    /// linearisation the levels are rotated to (0: none yet, the linear hierarchy).
    pub(super) corotated: Option<(CorotatedLevels, u64)>,
    /// The finest level's locally smoothed nodes at that linearisation
    /// ([`MultigridParams::local_smoothing_strain`]; `None`: the extra degree everywhere).
    pub(super) local: Option<LocalSet>,
}

/// Nodes of strained cells and the cells their rows of the operator need.
pub(crate) struct LocalSet {
    pub(super) nodes: Vec<u32>,
    pub(super) cells: CellSubset,
}

/// Waits for (and puts back) a corotated coarsest-level refresh still in flight.
pub(super) fn finish_coarsest_refresh(cache: &mut Option<MultilevelCache>) {
    if let Some(MultilevelCache { pre: MultilevelPre::Mg(mg), .. }) = cache.as_mut() {
        mg.finish_coarsest_refresh();
    }
}

pub(super) enum MultilevelPre {
    Mg(Multigrid),
    Bpx(Bpx),
}

/// Steps between two rebuilds of the adaptive leaves' corotational hierarchy (see
/// [`Simulation::lags_tangent`]).
pub(crate) const LAGGED_TANGENT_STEPS: usize = 4;

impl Simulation {
    /// `y = c_m M x + c_k K x + c_s K_springs x`.
    pub(crate) fn apply_system(&self, cm: f64, ck: f64, cs: f64, x: &[f64], y: &mut [f64]) {
        match self.current_lin() {
            Some(lin) => self.apply_tangent_combined(lin, cm, ck, x, y),
            None => self.matrix_free.apply_combined(ck, cm, x, y),
        }
        if cs != 0.0 {
            for s in self.springs.iter().flatten() {
                s.apply_add(cs, x, y);
            }
        }
    }

    /// The operator CG solves: `apply_system` plus the rows of a contact solve in progress
    /// (the multigrid sees them too: `run_pcg`).
    fn apply_solve_operator(&self, cm: f64, ck: f64, cs: f64, x: &[f64], y: &mut [f64]) {
        self.apply_system(cm, ck, cs, x, y);
        self.apply_contact_rows(x, y);
        if let Some(op) = &self.coupling_op {
            op.apply_add(x, y);
        }
    }

    /// `y = K x` (elastic stiffness only).
    pub fn apply_stiffness(&self, x: &[f64], y: &mut [f64]) {
        self.apply_system(0.0, 1.0, 0.0, x, y);
    }

    /// `y = M x`.
    pub fn apply_mass(&self, x: &[f64], y: &mut [f64]) {
        self.apply_system(1.0, 0.0, 0.0, x, y);
    }

    /// Mask of hierarchical coefficients dropped because their vertex is fixed.
    pub(crate) fn dropped_coefficients(&self) -> Vec<bool> {
        let mut d = vec![false; 3 * self.body.hierarchy.n_coefficients];
        for (node, &c) in self.body.hierarchy.fine_node_coefficients().iter().enumerate() {
            for a in 0..3 {
                if self.constraints.fixed[3 * node + a] {
                    d[3 * c as usize + a] = true;
                }
            }
        }
        d
    }

    /// The multigrid's level spaces of the current discretization (built once per leaf set
    /// and coarsest size).
    pub(super) fn level_spaces(&mut self) -> crate::discretization::LevelSpaces {
        let key = self.multigrid.coarse_max_dofs;
        match &self.levels {
            Some((k, l)) if *k == key => l.clone(),
            _ => {
                let l = self.disc.multigrid_levels(key);
                self.levels = Some((key, l.clone()));
                l
            }
        }
    }

    /// `z = B r` with the preconditioner of the static system `K + K_s` (for tests of its
    /// symmetry; `r` and `z` on the DOF nodes).
    #[doc(hidden)]
    pub fn apply_static_preconditioner(&mut self, r: &[f64]) -> Vec<f64> {
        let mut z = vec![0.0; r.len()];
        self.prepare_multilevel(0.0, 1.0, 1.0);
        let mut cache = self.multilevel.take();
        {
            let this = &*self;
            let fine = |p: &[f64], q: &mut [f64]| this.apply_system(0.0, 1.0, 1.0, p, q);
            let spaces = this.levels.as_ref().map(|l| l.1.clone()).expect("prepared");
            if let Some(MultilevelPre::Mg(mg)) = cache.as_mut().map(|c| &mut c.pre) {
                mg.with_fine(spaces.levels(), &fine).apply(r, &mut z);
            }
        }
        finish_coarsest_refresh(&mut cache);
        self.multilevel = cache;
        z
    }

    /// The uniform linear system `c_m M + c_k K + c_s K_s` by its fine cells.
    fn fine_cells(&self, cm: f64, ck: f64, cs: f64) -> FineCells<'_> {
        let body = &self.body;
        let l = body.max_level();
        let h = body.cell_size(l);
        let (lambda, mu) = self.material.lame();
        let (k1, m1) = (unit_stiffness(lambda, mu), crate::fem::hex8::unit_mass());
        let ms = self.material.density * h * h;
        let cell_matrix: CellBlocks = std::array::from_fn(|e| std::array::from_fn(|m| {
            let (i, j) = (3 * (e / 8) + m / 3, 3 * (e % 8) + m % 3);
            ck * k1[(i, j)] + cm * ms * m1[(i, j)]
        }));
        let weights: Vec<f64> = body.octree.levels[l as usize].fill.iter().map(|f| f * h).collect();
        let springs = if cs == 0.0 { Vec::new() } else { self.springs.iter().flatten().map(|s| (s.tie.entries.clone(), cs * s.stiffness)).collect() };
        FineCells { hierarchy: &body.hierarchy, octree: &body.octree, cell_matrix, weights: std::borrow::Cow::Owned(weights), springs, fixed: &self.constraints.fixed }
    }

    /// The bases that live on the octree hierarchy need every leaf at the finest level.
    pub(super) fn check_basis(&self) -> Result<(), SimulationError> {
        if !self.disc.is_uniform() && matches!(self.solver.basis, Basis::Hierarchical | Basis::Bpx) {
            return Err(SimulationError::BasisNeedsUniformLeaves { basis: self.solver.basis.name() });
        }
        Ok(())
    }

    /// Bytes held by the cached multilevel preconditioner (0 when none is built), the
    /// coarsest level's Cholesky factor included: the sum of
    /// [`preconditioner_parts`](Self::preconditioner_parts).
    pub fn preconditioner_bytes(&self) -> usize {
        self.preconditioner_parts().iter().map(|p| p.1).sum()
    }

    /// The preconditioner's bytes by part (levels, corotated levels, work vectors, the
    /// coarsest factor): `(name, bytes)`; empty when none is built.
    pub fn preconditioner_parts(&self) -> Vec<(String, usize)> {
        let mut out = match self.multilevel.as_ref().map(|c| &c.pre) {
            Some(MultilevelPre::Mg(m)) => m.memory_parts(),
            Some(MultilevelPre::Bpx(b)) => vec![("bpx".into(), b.bytes())],
            None => Vec::new(),
        };
        if let Some((c, _)) = self.multilevel.as_ref().and_then(|c| c.corotated.as_ref()) {
            out.extend(c.memory_parts());
        }
        out
    }

    /// Drops the cached multilevel preconditioner (rebuilt at the next solve).
    pub fn invalidate_preconditioner(&mut self) {
        self.multilevel = None;
    }

    /// The assembled system matrix `c_m M + c_k K + c_s K_s` (springs included).
    /// With a nonlinear law, `K` is the tangent of the last linearisation.
    pub fn system_matrix(&self, cm: f64, ck: f64, cs: f64) -> BlockSparseMatrix {
        self.system_matrix_of(&self.stiffness_values(), cm, ck, cs)
    }

    pub(crate) fn system_matrix_of(&self, kvals: &[[f64; 9]], cm: f64, ck: f64, cs: f64) -> BlockSparseMatrix {
        let k = &self.ops.assembled().stiffness;
        let vals: Vec<[f64; 9]> = kvals
            .iter()
            .zip(&self.ops.assembled().mass)
            .map(|(kb, mb)| {
                let mut o = [0.0; 9];
                for q in 0..9 {
                    o[q] = ck * kb[q] + cm * mb[q];
                }
                o
            })
            .collect();
        let mut a = BlockSparseMatrix { n: k.n, row_ptr: k.row_ptr.clone(), cols: k.cols.clone(), vals };
        if cs != 0.0 {
            for s in self.springs.iter().flatten() {
                for &(np, wp) in &s.tie.entries {
                    for &(nq, wq) in &s.tie.entries {
                        let v = cs * s.stiffness * wp * wq;
                        if v != 0.0 {
                            let e = a.block_index(np as usize, nq as usize).expect("spring nodes share a cell") as usize;
                            a.vals[e][0] += v;
                            a.vals[e][4] += v;
                            a.vals[e][8] += v;
                        }
                    }
                }
            }
        }
        a
    }

    /// Identifies the operator `c_m M + c_k K + c_s K_s` while it does not change (the
    /// linear law between edits of the system); `None` for a nonlinear law's tangent,
    /// which changes at every linearisation.
    pub(crate) fn operator_key(&self, cm: f64, ck: f64, cs: f64) -> Option<[u64; 4]> {
        (!self.nonlinear()).then(|| [cm.to_bits(), ck.to_bits(), cs.to_bits(), self.system_version])
    }

    /// Whether the multigrid over adaptive leaves is built from the corotational tangent of
    /// every `LAGGED_TANGENT_STEPS`-th step (the default tangent preconditioner there: the
    /// corotated coarse levels exist for the uniform level only).
    pub(super) fn lags_tangent(&self) -> bool {
        self.law == Law::Corotational && self.solver.basis == Basis::Multigrid && self.tangent_preconditioner == TangentPreconditioner::Corotated && !self.in_newton && !self.disc.is_uniform()
    }

    /// Builds (or reuses) the multilevel preconditioner for `(c_m, c_k, c_s)`.
    /// Returns the seconds spent building (0 when reused).
    pub(crate) fn prepare_multilevel(&mut self, cm: f64, ck: f64, cs: f64) -> f64 {
        let basis = self.solver.basis;
        if !matches!(basis, Basis::Bpx | Basis::Multigrid) {
            return 0.0;
        }
        // A nonlinear law's tangent changes at every linearisation: rebuild (keyed on the
        // linearisation) or reuse the hierarchy of the linear system.
        let mode = self.tangent_preconditioner;
        let rebuild = self.nonlinear() && mode == TangentPreconditioner::Rebuild;
        let lagged = self.lags_tangent() && self.lin.is_some();
        let version = if rebuild {
            self.lin.as_ref().map_or(0, |l| l.version)
        } else if lagged {
            // Corotational adaptive leaves: the hierarchy follows the rotations of the first
            // step of every `LAGGED_TANGENT_STEPS` (the CG's operator is always the current
            // tangent; the V-cycle of a slightly older one still preconditions it well).
            let epoch = (self.adaptive.as_ref().map_or(0, |a| a.steps) / LAGGED_TANGENT_STEPS) as u64;
            let cells = self.disc.cells().len();
            if self.tangent_epoch.as_ref().is_none_or(|(e, r)| *e != epoch || r.len() != cells) {
                self.tangent_epoch = Some((epoch, self.lin.as_ref().expect("checked").rotations.clone()));
            }
            epoch + 1
        } else {
            0
        };
        let key = (cm.to_bits(), ck.to_bits(), cs.to_bits(), self.system_version ^ (version << 32), basis);
        if self.multilevel.as_ref().is_some_and(|c| c.key == key) {
            return 0.0;
        }
        let t0 = Instant::now();
        let levels = self.level_spaces();
        // The finest level's power iteration runs matrix-free on the operator the levels are
        // built from: the current tangent when rebuilding, else the linear system.
        let linear_fine = !rebuild && !lagged && self.nonlinear();
        let epoch_rotations = if lagged { self.tangent_epoch.as_ref().map(|(_, r)| r.as_slice()) } else { None };
        let fine = |p: &[f64], q: &mut [f64]| {
            if let Some(r) = epoch_rotations {
                self.matrix_free.apply_rotated(ck, cm, r, p, q);
                if cs != 0.0 {
                    for s in self.springs.iter().flatten() {
                        s.apply_add(cs, p, q);
                    }
                }
            } else if linear_fine {
                self.matrix_free.apply_combined(ck, cm, p, q);
                if cs != 0.0 {
                    for s in self.springs.iter().flatten() {
                        s.apply_add(cs, p, q);
                    }
                }
            } else {
                self.apply_system(cm, ck, cs, p, q)
            }
        };
        // The uniform linear hierarchy of a multigrid is built from the fine cells (no
        // assembled fine matrix: the set-up's memory follows the coarse levels); the rest
        // from the assembled system.
        let from_cells = !rebuild && basis == Basis::Multigrid && self.disc.is_uniform() && 3 * self.disc.dof_nodes() > self.multigrid.coarse_max_dofs;
        let ops = if from_cells {
            LevelOperators::from_fine_cells(&self.fine_cells(cm, ck, cs), &self.multigrid, &fine)
        } else {
            let a = match epoch_rotations {
                Some(r) => self.system_matrix_of(&self.assemble_rotated(r), cm, ck, cs),
                None if rebuild => self.system_matrix(cm, ck, cs),
                None => self.system_matrix_of(&self.ops.assembled().stiffness.vals, cm, ck, cs),
            };
            LevelOperators::new_with(levels.levels(), a, &self.constraints.fixed, &self.multigrid, Some(&fine))
        };
        let mut corotated = None;
        let pre = match basis {
            Basis::Multigrid => {
                // On adaptive leaves the second first-coarse cycle saves no CG iteration
                // (its first coarse level is a Galerkin product, as costly as the leaves).
                let mut params = self.multigrid;
                if params.first_coarse_cycles == 0 && !self.disc.is_uniform() {
                    params.first_coarse_cycles = 1;
                }
                let mut mg = Multigrid::new(ops, params);
                if self.corotates_levels() {
                    let l = self.body.max_level();
                    let h = self.body.cell_size(l);
                    let fill = &self.body.octree.levels[l as usize].fill;
                    let (lambda, mu) = self.material.lame();
                    let k1 = unit_stiffness(lambda, mu);
                    let blocks: CellBlocks = std::array::from_fn(|e| std::array::from_fn(|m| k1[(3 * (e / 8) + m / 3, 3 * (e % 8) + m % 3)]));
                    let weights: Vec<f64> = fill.iter().map(|f| f * h).collect();
                    corotated = Some((CorotatedLevels::new(&mg, &self.body.hierarchy, &self.body.octree, &blocks, &weights, fill, ck), 0));
                }
                // CG always applies the finest level matrix-free (`with_fine`).
                mg.drop_finest_matrix();
                mg.release_setup_data();
                MultilevelPre::Mg(mg)
            }
            _ => MultilevelPre::Bpx(Bpx::new(&ops, true)),
        };
        self.multilevel = Some(MultilevelCache { key, pre, corotated, local: None });
        t0.elapsed().as_secs_f64()
    }

    /// `Corotated`: rotates the multigrid's levels to the current linearisation (part of
    /// the step's cost, not of the one-time set-up).
    #[cfg(test)]
    pub(crate) fn corotate_levels(&mut self) {
        let mut cache = self.multilevel.take();
        rayon::in_place_scope(|scope| {
            self.corotate_levels_in(scope, &mut cache);
        });
        finish_coarsest_refresh(&mut cache);
        self.multilevel = cache;
    }

    /// As [`corotate_levels`](Self::corotate_levels), the coarsest level refactorised by a
    /// task of `scope` that the next V-cycle waits for at the coarsest level.
    /// Returns whether there was anything to refresh.
    pub(crate) fn corotate_levels_in(&self, scope: &rayon::Scope<'_>, cache: &mut Option<MultilevelCache>) -> bool {
        if !self.corotates_levels() {
            return false;
        }
        let (Some(lin), Some(cache)) = (self.lin.as_ref(), cache.as_mut()) else { return false };
        if let (Some((levels, version)), MultilevelPre::Mg(mg)) = (cache.corotated.as_mut(), &mut cache.pre) {
            if *version != lin.version {
                let change = self.rotated_diagonal_change_at(&lin.rotations);
                let polar = |ms: &mut [[f64; 9]]| corotational::polar_rotations(ms);
                levels.corotate_in(scope, mg, &lin.rotations, &change, &polar);
                *version = lin.version;
                // (While the coarsest level is refactorised.)
                cache.local = self.local_set(&lin.strain);
                // Without the local step (an infinite threshold, or no cell strained that
                // much), one more Chebyshev degree on the whole finest level, where the
                // cells' own rotations and strains differ from their neighbours' (the
                // coarse levels see them only averaged): on mildly strained bodies it saves
                // a CG iteration (the bench's beam: 1 instead of 2 for 1 %).
                mg.set_fine_smoother_degree(self.multigrid.smoother_degree + cache.local.as_ref().is_none_or(|l| l.nodes.is_empty()) as usize);
                return true;
            }
        }
        false
    }

    /// The nodes of the finest cells whose strain is not below
    /// [`MultigridParams::local_smoothing_strain`] (`strain` per body cell), without the
    /// nodes that have a fixed DOF, and the cells those nodes' rows need; `None` where the
    /// threshold is infinite (or no strains were evaluated).
    pub(crate) fn local_set(&self, strain: &[f64]) -> Option<LocalSet> {
        let tau = self.multigrid.local_smoothing_strain;
        let cell_nodes = self.disc.cells();
        if tau == f64::INFINITY || strain.len() != cell_nodes.len() {
            return None;
        }
        // (Serial: it runs while the other thread refactorises the coarsest level; split
        // into parallel passes it took longer.)
        let n = self.u.len() / 3;
        let mut mark = vec![false; n];
        for (nodes, &e) in cell_nodes.iter().zip(strain) {
            if !(e < tau) {
                for &v in nodes {
                    mark[v as usize] = true;
                }
            }
        }
        let fixed = &self.constraints.fixed;
        for (i, m) in mark.iter_mut().enumerate() {
            *m &= !(fixed[3 * i] || fixed[3 * i + 1] || fixed[3 * i + 2]);
        }
        let nodes: Vec<u32> = (0..n as u32).filter(|&i| mark[i as usize]).collect();
        let cells = if nodes.is_empty() { CellSubset::default() } else { self.matrix_free.subset_touching(&mark) };
        Some(LocalSet { nodes, cells })
    }

    /// `q = (c_m M + c_k R K Rᵀ + c_s K_s) p` on the rows of `set`'s nodes (the rest of `q`
    /// is scratch): the corotational system of `lin` over the cells of those nodes only.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn apply_system_local(&self, set: &LocalSet, lin: &Linearization, cm: f64, ck: f64, cs: f64, p: &[f64], q: &mut [f64]) {
        self.matrix_free.apply_rotated_subset(&set.cells, ck, cm, &lin.rotations, p, q);
        if cs != 0.0 {
            for s in self.springs.iter().flatten() {
                s.apply_add(cs, p, q);
            }
        }
    }

    /// Runs projected PCG on `(c_m M + c_k K + c_s K_s) x = b` with the configured basis.
    /// Returns the CG info and the preconditioner set-up time.
    pub(crate) fn run_cg(&mut self, cm: f64, ck: f64, cs: f64, b: &[f64], x: &mut [f64], monitor: Option<&mut dyn FnMut(usize, &[f64])>) -> (CgInfo, f64) {
        self.run_cg_from(cm, ck, cs, b, x, monitor, None, None)
    }

    /// [`run_cg`](Self::run_cg) started by [`SolutionHistory::start`] when `history` holds
    /// solutions (`x` then only gives the prescribed values of fixed DOFs). `phases`
    /// receives the times of the refresh, the start and the PCG iterations.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn run_cg_from(&mut self, cm: f64, ck: f64, cs: f64, b: &[f64], x: &mut [f64], monitor: Option<&mut dyn FnMut(usize, &[f64])>, history: Option<&mut SolutionHistory>, phases: Option<&mut StepPhases>) -> (CgInfo, f64) {
        let setup = self.prepare_multilevel(cm, ck, cs);
        let mut cache = self.multilevel.take();
        // The corotated coarsest level is refactorised by a task of this scope while the
        // other levels are refreshed, the start is computed and the first V-cycle descends
        // to it.
        let info = rayon::in_place_scope(|scope| {
            let t0 = Instant::now();
            let refreshed = self.corotate_levels_in(scope, &mut cache);
            let t1 = Instant::now();
            let this = &*self;
            let started = history.as_ref().is_some_and(|h| !h.solutions().is_empty());
            let key = if this.contact_op.is_some() || this.coupling_op.is_some() { None } else { this.operator_key(cm, ck, cs) };
            let known = history.and_then(|h| h.start(&mut |p, q| this.apply_solve_operator(cm, ck, cs, p, q), b, x, &this.constraints.fixed, key));
            let t2 = Instant::now();
            let info = self.run_pcg(cm, ck, cs, b, x, monitor, &mut cache, known);
            if let Some(p) = phases {
                // (0 exactly where the phase had nothing to do.)
                p.preconditioner_refresh = if refreshed { (t1 - t0).as_secs_f64() } else { 0.0 };
                p.start = if started { (t2 - t1).as_secs_f64() } else { 0.0 };
                p.cg = t2.elapsed().as_secs_f64();
            }
            info
        });
        self.multilevel = cache;
        (info, setup)
    }

    /// The PCG solve of [`run_cg`](Self::run_cg) with the prepared preconditioner `cache`.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn run_pcg(&self, cm: f64, ck: f64, cs: f64, b: &[f64], x: &mut [f64], monitor: Option<&mut dyn FnMut(usize, &[f64])>, cache: &mut Option<MultilevelCache>, known: Option<StartProducts>) -> CgInfo {
        let params = CgParams { tolerance: self.solver.tolerance, max_iterations: self.solver.max_iterations };
        let this = &*self;
        let fixed = &this.constraints.fixed;
        let mut apply = |p: &[f64], q: &mut [f64]| this.apply_solve_operator(cm, ck, cs, p, q);
        let info = match this.solver.basis {
            Basis::Nodal => pcg_from(&mut apply, &mut Identity, b, x, fixed, &params, monitor, known),
            Basis::Jacobi => {
                let k = &this.ops.assembled().stiffness;
                let kvals = this.stiffness_values();
                let mut terms = vec![(ck, &*kvals)];
                if cm != 0.0 {
                    terms.push((cm, &this.ops.assembled().mass));
                }
                let mut diag = k.diagonal_blocks(&terms);
                if cs != 0.0 {
                    for s in this.springs.iter().flatten() {
                        for &(i, w) in &s.tie.entries {
                            let w2 = cs * s.stiffness * w * w;
                            let d = &mut diag[i as usize];
                            d[0] += w2;
                            d[4] += w2;
                            d[8] += w2;
                        }
                    }
                }
                let mut pre = BlockJacobi::new(&diag);
                pcg_from(&mut apply, &mut pre, b, x, fixed, &params, monitor, known)
            }
            Basis::Hierarchical => {
                let dropped = this.dropped_coefficients();
                let mut pre = HierarchicalPreconditioner::new(&this.body.hierarchy, &dropped);
                pcg_from(&mut apply, &mut pre as &mut dyn Preconditioner, b, x, fixed, &params, monitor, known)
            }
            Basis::Bpx | Basis::Multigrid => {
                let spaces = this.levels.as_ref().map(|l| l.1.clone()).expect("prepared with the preconditioner");
                let h = spaces.levels();
                let (pre, local_set) = match cache.as_mut() {
                    Some(c) => (Some(&mut c.pre), c.local.as_ref()),
                    None => (None, None),
                };
                match pre {
                    Some(MultilevelPre::Mg(mg)) => {
                        // The fine level of the V-cycle applies the current operator, or
                        // the linear one the hierarchy was built from (Newton iterations).
                        let linear_fine = this.linear_fine_level();
                        let fine = |p: &[f64], q: &mut [f64]| {
                            if linear_fine {
                                this.matrix_free.apply_combined(ck, cm, p, q);
                                if cs != 0.0 {
                                    for s in this.springs.iter().flatten() {
                                        s.apply_add(cs, p, q);
                                    }
                                }
                            } else {
                                this.apply_system(cm, ck, cs, p, q)
                            }
                        };
                        // The corotated levels' local smoothing step: the rotated kernel on
                        // the cells of the strained nodes only.
                        // (Only with the corotated levels of the current corotational
                        // linearisation: the set was made for them.)
                        let lin = this.current_lin().filter(|l| this.corotates_levels() && !l.matrix_tangent && l.rotations.len() == this.disc.cells().len());
                        let local_apply = |p: &[f64], q: &mut [f64]| {
                            if let (Some(set), Some(lin)) = (local_set, lin) {
                                this.apply_system_local(set, lin, cm, ck, cs, p, q);
                            }
                        };
                        let local = local_set.filter(|set| !set.nodes.is_empty() && lin.is_some()).map(|set| LocalSmoothing { nodes: &set.nodes, apply: &local_apply });
                        match this.rotated_nodes() {
                            Some(rot) => {
                                let mut pre = super::nonlinear::RotatedPreconditioner { inner: mg.with_fine(h, &fine), rotations: rot, tmp: vec![0.0; b.len()], tmp2: vec![0.0; b.len()] };
                                pcg_from(&mut apply, &mut pre, b, x, fixed, &params, monitor, known)
                            }
                            None => match this.contact_op.as_ref().filter(|op| !op.is_empty()) {
                                // A contact solve: its rows on the finest level, their
                                // diagonal in its smoother, their Galerkin products on the
                                // coarse levels (kept there until the rows change).
                                Some(op) => {
                                    let rows: Vec<crate::solver::multigrid::PointRow<'_>> = op.rows.iter().map(|(t, s)| (&t.entries[..], *s)).collect();
                                    mg.set_coarse_rows(h, &rows);
                                    let saved = mg.add_fine_diagonal(&op.diagonal_blocks());
                                    let fine_contact = |p: &[f64], q: &mut [f64]| {
                                        fine(p, q);
                                        this.apply_contact_rows(p, q);
                                    };
                                    let info = pcg_from(&mut apply, &mut mg.with_fine_local(h, &fine_contact, local), b, x, fixed, &params, monitor, known);
                                    mg.restore_fine_diagonal(&saved);
                                    info
                                }
                                None => {
                                    // (Puts back the coarse levels a contact solve changed.)
                                    mg.set_coarse_rows(h, &[]);
                                    pcg_from(&mut apply, &mut mg.with_fine_local(h, &fine, local), b, x, fixed, &params, monitor, known)
                                }
                            },
                        }
                    }
                    Some(MultilevelPre::Bpx(bpx)) => match this.rotated_nodes() {
                        Some(rot) => {
                            let mut pre = super::nonlinear::RotatedPreconditioner { inner: bpx.with(h), rotations: rot, tmp: vec![0.0; b.len()], tmp2: vec![0.0; b.len()] };
                            pcg_from(&mut apply, &mut pre, b, x, fixed, &params, monitor, known)
                        }
                        None => pcg_from(&mut apply, &mut bpx.with(h), b, x, fixed, &params, monitor, known),
                    },
                    None => unreachable!("prepared above"),
                }
            }
        };
        finish_coarsest_refresh(cache);
        info
    }

}
