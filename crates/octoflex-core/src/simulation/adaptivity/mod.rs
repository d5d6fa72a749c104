//! Adaptive mechanical leaves (`N_FE`) of a [`Simulation`]: the refine / merge criterion,
//! the regions held at a level, and the switch of the discretization with the state
//! carried over.
//!
//! An adaptation refines the leaves whose indicator is high and merges 8 siblings whose
//! indicators are all low ([`criterion`]), then switches the simulation to the new leaves:
//! the displacement, velocity and warm-start vectors are the old field evaluated at the
//! new DOF nodes (exact for refinements: the spaces are nested), the constraints are made
//! again from their rules, the loads are tied again and the operators rebuilt. Around a
//! spring or a force the leaves are kept at the finest level, where a fixed box's boundary
//! crosses them at `fixed_level` (its interior, all held, at `min_level`).

mod criterion;

pub use criterion::{leaf_indicators, AdaptParams};

use super::error::SimulationError;
use super::info::AdaptInfo;
use super::loads::SpringId;
use super::simulation::Simulation;
use crate::assembly::cell_materials::CellMaterials;
use crate::assembly::coarse_material::{CondensationCache, LeafMatrices};
use crate::discretization::{active_children, parent_key, AdaptiveMesh, Discretization, Leaf, LeafSet, Tie};
use crate::geometry::lattice::unpack;
use rayon::prelude::*;
use std::collections::{BTreeMap, BTreeSet};
use std::time::Instant;

/// A region whose leaves are kept at one level.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForcedLevel {
    pub lo: [f64; 3],
    pub hi: [f64; 3],
    pub level: u32,
    /// Level of the leaves lying entirely inside the box, if different (a fixed box: its
    /// interior is all held, so it needs no resolution; only the leaves crossing its
    /// boundary keep `level`).
    pub interior: Option<u32>,
}

/// What the adaptive leaves keep between adaptations.
#[derive(Debug)]
pub(crate) struct AdaptiveState {
    pub params: AdaptParams,
    pub cache: CondensationCache,
    /// Regions given to [`Simulation::force_level`].
    pub forced: Vec<ForcedLevel>,
    /// Regions of the fixed boxes (checked before `forced`).
    pub held: Vec<ForcedLevel>,
    /// Finest-level regions around spring anchors (by spring id) and point forces.
    pub spring_regions: Vec<(SpringId, ForcedLevel)>,
    pub force_regions: Vec<ForcedLevel>,
    /// Steps since adaptivity was switched on (the adaptation schedule).
    pub steps: usize,
    /// The surface vertices' ties on the current leaves.
    pub surface_ties: Vec<Tie>,
}

impl AdaptiveState {
    /// The matrices of every leaf of `disc` for `material` and `law`. The Neo-Hookean law
    /// integrates every leaf with its fill ratio (there is no condensed hyperelastic
    /// element), so its linear hierarchy takes the fill ratio too: at small strain the
    /// law is then exactly the linear one it is preconditioned by.
    pub fn cell_matrices(&self, disc: &Discretization, materials: &CellMaterials, law: crate::fem::Law) -> Vec<LeafMatrices> {
        let mode = if law == crate::fem::Law::NeoHookean { crate::assembly::coarse_material::CoarseMaterial::FillRatio } else { self.params.coarse_material };
        let body = disc.body();
        (0..disc.cells().len())
            .into_par_iter()
            .map(|c| {
                let l = disc.cell(c);
                materials.leaf_matrices(&body.octree, body.root.size, l.level, l.key, mode, &self.cache)
            })
            .collect()
    }
}

impl Simulation {
    /// Switches adaptive mechanical leaves on (`Some`: every leaf at `params.min_level`
    /// first, then refined where the body is held, pulled or strained) or off (`None`:
    /// every leaf at the finest level). The state is carried over to the new leaves.
    pub fn set_adaptive(&mut self, params: Option<AdaptParams>) -> Result<(), SimulationError> {
        match params {
            None => {
                if self.adaptive.take().is_some() {
                    self.switch_to(self.base_discretization());
                }
                Ok(())
            }
            Some(p) => {
                check_params(&p, self.body.max_level())?;
                self.adaptive = Some(AdaptiveState {
                    params: p,
                    cache: CondensationCache::default(),
                    forced: Vec::new(),
                    held: Vec::new(),
                    spring_regions: Vec::new(),
                    force_regions: Vec::new(),
                    steps: 0,
                    surface_ties: Vec::new(),
                });
                // Regions for what is already held and loaded.
                for rule in self.fix_rules.clone() {
                    if let super::constraints::FixRule::Box { lo, hi, .. } = rule {
                        self.hold_box_region(lo, hi);
                    }
                }
                let loads: Vec<([f64; 3], Option<SpringId>)> = self
                    .springs
                    .iter()
                    .enumerate()
                    .filter_map(|(i, s)| s.as_ref().map(|s| (s.rest, Some(i))))
                    .chain(self.point_loads.iter().map(|p| (self.anchor_point(&p.anchor), None)))
                    .collect();
                for (at, id) in loads {
                    self.add_load_region(at, id);
                }
                self.switch_to(Discretization::adaptive(self.body.clone(), LeafSet::uniform(&self.body.octree, p.min_level)));
                self.settle();
                Ok(())
            }
        }
    }

    /// The adaptive parameters (`None` on the uniform level).
    pub fn adaptive_params(&self) -> Option<&AdaptParams> {
        self.adaptive.as_ref().map(|a| &a.params)
    }

    /// The rest position of an anchor (its fine cell's trilinear point).
    fn anchor_point(&self, a: &super::loads::Anchor) -> [f64; 3] {
        let body = &self.body;
        let l = body.max_level();
        let h = body.cell_size(l);
        let c = unpack(body.octree.levels[l as usize].keys[a.fine_cell as usize]);
        let mut p = [0.0; 3];
        for (k, w) in a.weights.iter().enumerate() {
            let o = crate::geometry::lattice::corner_offset(k);
            for x in 0..3 {
                p[x] += w * (body.root.origin[x] + (c[x] + o[x]) as f64 * h);
            }
        }
        p
    }

    /// A fixed box keeps the leaves crossing its boundary at `fixed_level` (they never
    /// change after, so the held nodes and the field never jump there), its interior at
    /// `min_level`; the leaves adapt to it at once.
    pub(super) fn hold_box(&mut self, lo: [f64; 3], hi: [f64; 3]) {
        self.hold_box_region(lo, hi);
        self.settle();
    }

    fn hold_box_region(&mut self, lo: [f64; 3], hi: [f64; 3]) {
        let Some(a) = self.adaptive.as_mut() else { return };
        let p = a.params;
        let level = p.fixed_level.unwrap_or(p.max_level.saturating_sub(1)).clamp(p.min_level, p.max_level);
        a.held.push(ForcedLevel { lo, hi, level, interior: Some(p.min_level) });
    }

    /// Where a load acts (a spring `id`, or a force) the body is resolved at the finest
    /// level, one `min_level` cell wide; the leaves adapt to it at once.
    pub(super) fn resolve_load(&mut self, at: [f64; 3], id: Option<SpringId>) {
        self.add_load_region(at, id);
        self.settle();
    }

    fn add_load_region(&mut self, at: [f64; 3], id: Option<SpringId>) {
        let r = 0.5 * self.body.cell_size(self.adaptive.as_ref().map_or(0, |a| a.params.min_level));
        let Some(a) = self.adaptive.as_mut() else { return };
        let region = ForcedLevel { lo: std::array::from_fn(|c| at[c] - r), hi: std::array::from_fn(|c| at[c] + r), level: a.params.max_level, interior: None };
        match id {
            Some(id) => a.spring_regions.push((id, region)),
            None => a.force_regions.push(region),
        }
    }

    /// Adapts until the forced regions have their levels (one level per adaptation).
    fn settle(&mut self) -> AdaptInfo {
        let mut total = AdaptInfo { leaves: self.disc.cells().len(), dofs: self.dofs(), ..Default::default() };
        let levels = self.adaptive.as_ref().map_or(0, |a| a.params.max_level);
        for _ in 0..=levels {
            let more = self.adapt();
            total.refined += more.refined;
            total.merged += more.merged;
            total.jump = total.jump.max(more.jump);
            total.merges_withdrawn |= more.merges_withdrawn;
            total.leaves = more.leaves;
            total.dofs = more.dofs;
            total.wall_time += more.wall_time;
            if more.refined + more.merged == 0 {
                break;
            }
        }
        total
    }

    /// Keeps the leaves meeting the box `[lo, hi]` at `level` (refined or merged to it).
    pub fn force_level(&mut self, lo: [f64; 3], hi: [f64; 3], level: u32) -> Result<AdaptInfo, SimulationError> {
        super::simulation::check_finite("box corner", &lo)?;
        super::simulation::check_finite("box corner", &hi)?;
        let a = self.adaptive.as_mut().ok_or(SimulationError::NotAdaptive { what: "force_level" })?;
        if level < a.params.min_level || level > a.params.max_level {
            return Err(SimulationError::Level { level, min: a.params.min_level, max: a.params.max_level });
        }
        a.forced.push(ForcedLevel { lo, hi, level, interior: None });
        Ok(self.settle())
    }

    /// Forgets the regions given to [`force_level`](Self::force_level) (fixed boxes and
    /// loads keep theirs).
    pub fn clear_forced_levels(&mut self) {
        if let Some(a) = self.adaptive.as_mut() {
            a.forced.clear();
        }
    }

    /// The leaves as `(level, lower corner (m), size (m))` (uniform: every fine cell).
    pub fn leaves(&self) -> Vec<(u32, [f64; 3], f64)> {
        (0..self.disc.cells().len())
            .map(|c| {
                let l = self.disc.cell(c);
                let h = self.body.cell_size(l.level);
                let k = unpack(l.key);
                (l.level, std::array::from_fn(|x| self.body.root.origin[x] + k[x] as f64 * h), h)
            })
            .collect()
    }

    /// Per-leaf refinement indicator of the current state (empty on the uniform level).
    pub fn indicators(&self) -> Vec<f64> {
        let (Some(mesh), Some(a)) = (self.disc.mesh(), self.adaptive.as_ref()) else { return Vec::new() };
        let n = 3 * mesh.node_keys.len();
        let (mut un, mut vn) = (vec![0.0; n], vec![0.0; n]);
        mesh.expand(&self.u, &mut un);
        mesh.expand(&self.v, &mut vn);
        leaf_indicators(mesh, self.body.root.size, &un, &vn, a.params.rate_time)
    }

    /// Bytes held by the condensed-cell memo.
    pub fn condensation_bytes(&self) -> usize {
        self.adaptive.as_ref().map_or(0, |a| a.cache.bytes())
    }

    /// Multigrid DOFs per level, coarse first (after a solve).
    pub fn multigrid_levels(&self) -> Vec<usize> {
        match self.multilevel.as_ref().map(|c| &c.pre) {
            Some(super::operators::MultilevelPre::Mg(mg)) => mg.operators().levels.iter().map(|l| 3 * l.a.n).collect(),
            _ => Vec::new(),
        }
    }

    /// The adaptation a step starts with (every `interval` steps).
    pub(super) fn adapt_before_step(&mut self) -> Option<AdaptInfo> {
        let a = self.adaptive.as_ref()?;
        (a.params.interval > 0 && a.steps % a.params.interval == 0).then(|| self.adapt())
    }

    /// Refines and merges leaves by the indicator and the forced regions, carrying the
    /// state over. Refinement keeps the field exactly; merges are made only where they move
    /// no node by more than `coarsen_tolerance` (forced merges excepted). Nothing happens on
    /// the uniform level.
    pub fn adapt(&mut self) -> AdaptInfo {
        let t0 = Instant::now();
        let (Some(mesh), Some(state)) = (self.disc.mesh(), self.adaptive.as_ref()) else {
            return AdaptInfo { leaves: self.disc.cells().len(), dofs: self.dofs(), ..Default::default() };
        };
        let p = state.params;
        let nmax = self.body.max_level();
        let octree = &self.body.octree;
        let nn = 3 * mesh.node_keys.len();
        let (mut un, mut vn) = (vec![0.0; nn], vec![0.0; nn]);
        mesh.expand(&self.u, &mut un);
        mesh.expand(&self.v, &mut vn);
        let eta = leaf_indicators(mesh, self.body.root.size, &un, &vn, p.rate_time);
        let (refine_at, coarsen_at) = (p.refine_strain, p.coarsen_strain);
        let forced_level = |l: Leaf| -> Option<u32> {
            let h = self.body.cell_size(l.level);
            let c = unpack(l.key);
            let lo: [f64; 3] = std::array::from_fn(|x| self.body.root.origin[x] + c[x] as f64 * h);
            let meets = |f: &&ForcedLevel| (0..3).all(|x| lo[x] <= f.hi[x] && lo[x] + h >= f.lo[x]);
            let inside = |f: &ForcedLevel| (0..3).all(|x| lo[x] >= f.lo[x] && lo[x] + h <= f.hi[x]);
            let level_in = |f: &ForcedLevel| if inside(f) { f.interior.unwrap_or(f.level) } else { f.level };
            state
                .held
                .iter()
                .rev()
                .find(meets)
                .map(level_in)
                .or_else(|| state.spring_regions.iter().map(|r| &r.1).chain(&state.force_regions).filter(meets).map(|f| f.level).max())
                .or_else(|| state.forced.iter().rev().find(meets).map(level_in))
        };
        // Refinements, largest indicator first.
        let mut refine: Vec<(f64, usize)> = Vec::new();
        let mut forced_refine: Vec<usize> = Vec::new();
        for (i, l) in mesh.leaves.leaves.iter().enumerate() {
            match forced_level(*l) {
                Some(f) if f > l.level && l.level < nmax => forced_refine.push(i),
                Some(_) => {}
                None if l.level < p.max_level && eta[i] > refine_at => refine.push((eta[i], i)),
                None => {}
            }
        }
        refine.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        refine.truncate(p.max_changes);
        let refined: BTreeSet<usize> = refine.iter().map(|r| r.1).chain(forced_refine.iter().copied()).collect();
        // Merge groups: all active children of a parent are leaves, none refined, all low.
        let mut groups: BTreeMap<(u32, u64), Vec<usize>> = BTreeMap::new();
        for (i, l) in mesh.leaves.leaves.iter().enumerate() {
            if l.level > p.min_level && !refined.contains(&i) {
                groups.entry((l.level - 1, parent_key(l.key))).or_default().push(i);
            }
        }
        let mut merges: Vec<(f64, (u32, u64), bool)> = Vec::new();
        for (&(pl, pk), kids) in &groups {
            if kids.len() != active_children(octree, pl, pk).len() {
                continue;
            }
            let parent = Leaf { level: pl, key: pk };
            let forced = forced_level(parent).or_else(|| forced_level(mesh.leaf(kids[0])));
            let forced_merge = forced.is_some_and(|f| f <= pl);
            if forced.is_some() && !forced_merge {
                continue;
            }
            let worst = kids.iter().map(|&i| eta[i]).fold(0.0, f64::max);
            if forced_merge {
                merges.push((worst, (pl, pk), true));
                continue;
            }
            if worst >= coarsen_at {
                continue;
            }
            // Detail check on the children's corners: |u(v) − interpolation from the parent's corners|.
            let pc = mesh.leaves.corner_keys(parent);
            let corner_vals: Option<Vec<[f64; 3]>> = pc.iter().map(|&k| mesh.node_of_key(k).map(|v| [un[3 * v], un[3 * v + 1], un[3 * v + 2]])).collect();
            let Some(cv) = corner_vals else { continue };
            let base = unpack(pc[0]);
            let size = (1u32 << (nmax - pl)) as f64;
            let mut detail: f64 = 0.0;
            for &i in kids {
                for &v in &mesh.leaf_corners[i] {
                    let n = unpack(mesh.node_keys[v as usize]);
                    let t: [f64; 3] = std::array::from_fn(|x| (n[x] - base[x]) as f64 / size);
                    let w = crate::geometry::lattice::trilinear_weights(t);
                    for c in 0..3 {
                        let interp: f64 = (0..8).map(|a| w[a] * cv[a][c]).sum();
                        detail = detail.max((un[3 * v as usize + c] - interp).abs());
                    }
                }
            }
            if detail <= p.coarsen_tolerance {
                merges.push((worst, (pl, pk), false));
            }
        }
        merges.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let budget = p.max_changes.saturating_sub(refine.len());
        let mut kept: Vec<((u32, u64), bool)> = Vec::new();
        let mut free_merges = 0;
        for m in merges {
            if m.2 || free_merges < budget {
                free_merges += !m.2 as usize;
                kept.push((m.1, m.2));
            }
        }
        let build = |with_free_merges: bool| -> (Vec<Leaf>, usize, usize) {
            let merged: BTreeSet<(u32, u64)> = kept.iter().filter(|m| m.1 || with_free_merges).map(|m| m.0).collect();
            let mut out = Vec::with_capacity(mesh.leaves.len());
            for (i, l) in mesh.leaves.leaves.iter().enumerate() {
                if refined.contains(&i) {
                    out.extend(active_children(octree, l.level, l.key).into_iter().map(|key| Leaf { level: l.level + 1, key }));
                } else if l.level > 0 && merged.contains(&(l.level - 1, parent_key(l.key))) {
                    continue;
                } else {
                    out.push(*l);
                }
            }
            out.extend(merged.iter().map(|&(level, key)| Leaf { level, key }));
            (out, refined.len(), merged.len())
        };
        let mut info = AdaptInfo::default();
        let forced_changes = forced_refine.len() + kept.iter().filter(|m| m.1).count();
        let small = ((refine.len() + free_merges) as f64) < p.min_change_fraction * mesh.leaves.len() as f64;
        if (refined.is_empty() && kept.is_empty()) || (forced_changes == 0 && small) {
            info.leaves = mesh.leaves.len();
            info.dofs = self.dofs();
            info.wall_time = t0.elapsed().as_secs_f64();
            return info;
        }
        let (leaves, nr, nm) = build(true);
        let mut new_mesh = AdaptiveMesh::new(LeafSet::new(nmax, leaves));
        let mut jump = jump_to(mesh, &new_mesh, &self.u, &un);
        let (mut nr, mut nm) = (nr, nm);
        if jump > p.coarsen_tolerance && free_merges > 0 {
            let (leaves, r2, m2) = build(false);
            new_mesh = AdaptiveMesh::new(LeafSet::new(nmax, leaves));
            jump = jump_to(mesh, &new_mesh, &self.u, &un);
            nr = r2;
            nm = m2;
            info.merges_withdrawn = true;
        }
        self.switch_to(Discretization::from_mesh(self.body.clone(), new_mesh));
        info.refined = nr;
        info.merged = nm;
        info.jump = jump;
        info.leaves = self.disc.cells().len();
        info.dofs = self.dofs();
        info.wall_time = t0.elapsed().as_secs_f64();
        info
    }

    /// Installs a discretization with a zero state and no constraints (a restore sets
    /// them), rebuilding the operators and tying the loads and the surface again.
    pub(crate) fn install(&mut self, disc: Discretization) {
        self.disc = disc;
        self.levels = None;
        self.rebuild_operators();
        let n = 3 * self.disc.dof_nodes();
        self.u = vec![0.0; n];
        self.v = vec![0.0; n];
        self.last_dv = vec![0.0; n];
        self.dv_history.clear();
        self.constraints = super::constraints::Constraints::new(self.disc.dof_nodes());
        self.retie_loads();
        let ties: Vec<Tie> = match self.adaptive {
            Some(_) => self.body.embedding.points.iter().map(|p| super::loads::Anchor::of(p).tie(&self.disc)).collect(),
            None => Vec::new(),
        };
        if let Some(a) = self.adaptive.as_mut() {
            a.surface_ties = ties;
        }
    }

    /// Replaces the discretization, carrying the state (displacement, velocity, warm-start
    /// vectors) over to the new DOF nodes, and rebuilds what depends on it.
    pub(crate) fn switch_to(&mut self, new: Discretization) {
        let old = self.disc.clone();
        let uniform_mesh;
        let old_mesh = match old.mesh() {
            Some(m) => m,
            None => {
                // (The uniform level as a leaf set, to evaluate its field anywhere.)
                uniform_mesh = AdaptiveMesh::new(LeafSet::uniform(&self.body.octree, self.body.max_level()));
                &uniform_mesh
            }
        };
        let disc = &new;
        let rows: Vec<Vec<(u32, f64)>> = (0..disc.dof_nodes()).into_par_iter().map(|i| old_mesh.expansion_at_or_near(disc.dof_coords(i))).collect();
        let carry = |x: &[f64]| -> Vec<f64> {
            rows.iter()
                .flat_map(|e| {
                    let mut s = [0.0; 3];
                    for &(j, w) in e {
                        for c in 0..3 {
                            s[c] += w * x[3 * j as usize + c];
                        }
                    }
                    s
                })
                .collect()
        };
        let (u, v, dv) = (carry(&self.u), carry(&self.v), carry(&self.last_dv));
        let history: Vec<Vec<f64>> = self.dv_history.solutions().iter().map(|h| carry(h)).collect();
        self.install(new);
        (self.u, self.v, self.last_dv) = (u, v, dv);
        self.apply_fix_rules();
        for i in 0..self.u.len() {
            if self.constraints.fixed[i] {
                self.u[i] = self.constraints.prescribed[i];
                self.v[i] = 0.0;
                self.last_dv[i] = 0.0;
            }
        }
        self.dv_history.clear();
        for h in history.iter().rev() {
            self.dv_history.push(h, &self.constraints.fixed);
        }
    }
}

/// Largest change of any node of `old` if the state `u` (DOF values of `old`; `un` its
/// corner values) moved to `new`.
fn jump_to(old: &AdaptiveMesh, new: &AdaptiveMesh, u: &[f64], un: &[f64]) -> f64 {
    // New free values by evaluation of the old field, then the new field at old nodes.
    let nu: Vec<[f64; 3]> = (0..new.free_count())
        .into_par_iter()
        .map(|i| {
            let e = old.expansion_at_or_near(new.free_node_coords(i));
            let mut s = [0.0; 3];
            for (j, w) in e {
                for c in 0..3 {
                    s[c] += w * u[3 * j as usize + c];
                }
            }
            s
        })
        .collect();
    (0..old.node_keys.len())
        .into_par_iter()
        .map(|v| {
            // Old nodes outside every new leaf (corners of a refined, partly empty leaf
            // that no active child touches) carry no material: not a jump.
            let Some(e) = new.expansion_at_lattice_point(unpack(old.node_keys[v])) else { return 0.0 };
            let mut s = [0.0; 3];
            for (j, w) in e {
                for c in 0..3 {
                    s[c] += w * nu[j as usize][c];
                }
            }
            (0..3).map(|c| (s[c] - un[3 * v + c]).abs()).fold(0.0, f64::max)
        })
        .reduce(|| 0.0, f64::max)
}

fn check_params(p: &AdaptParams, nmax: u32) -> Result<(), SimulationError> {
    let bad = |m: String| Err(SimulationError::AdaptiveParams(m));
    if p.fixed_level.is_some_and(|l| l > nmax) {
        return bad(format!("fixed_level must be ≤ Nmax = {nmax}"));
    }
    if p.min_level > p.max_level || p.max_level > nmax {
        return bad(format!("need min_level ≤ max_level ≤ Nmax = {nmax} (got {} and {})", p.min_level, p.max_level));
    }
    if !(p.refine_strain > 0.0 && p.coarsen_strain >= 0.0 && p.coarsen_strain < p.refine_strain) {
        return bad(format!("need 0 ≤ coarsen_strain < refine_strain (got {} and {}): the gap is the hysteresis, e.g. 0.0025 and 0.01", p.coarsen_strain, p.refine_strain));
    }
    for (name, v) in [("rate_time", p.rate_time), ("coarsen_tolerance", p.coarsen_tolerance), ("min_change_fraction", p.min_change_fraction)] {
        if !(v.is_finite() && v >= 0.0) {
            return bad(format!("{name} must be finite and ≥ 0 (got {v})"));
        }
    }
    Ok(())
}
