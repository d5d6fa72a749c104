//! Implicit dynamics and static solves on an adaptive leaf set, with the state carried
//! across level changes.

use crate::assembly::coarse_material::{leaf_matrices, CondensationCache, LeafMatrices};
use super::criterion::{leaf_indicators, AdaptParams};
use crate::discretization::{active_children, parent_key, AdaptiveLevels, AdaptiveMesh, Expansion, Leaf, LeafSet};
use crate::assembly::BlockSparseMatrix;
use crate::fem::hex8::ReferenceElement;
use crate::fem::{Material, MaterialError};
use crate::geometry::embedding::embed_point;
use crate::geometry::lattice::{corner_offset, unpack};
use crate::geometry::octree::Body;
use crate::solver::cg::{pcg, CgParams};
use crate::solver::multigrid::{LevelOperators, Multigrid, MultigridParams};
use std::collections::{BTreeMap, BTreeSet};
use std::sync::Arc;
use std::time::Instant;
use thiserror::Error;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum AdaptiveError {
    #[error(transparent)]
    Material(#[from] MaterialError),
    #[error("time step must be finite and > 0 (got {0}); use e.g. dt = 0.01 s")]
    TimeStep(f64),
    #[error("invalid adaptive parameter: {0}")]
    Params(String),
    #[error("{what} must be finite (got {value:?})")]
    NonFinite { what: &'static str, value: [f64; 3] },
    #[error("no spring with id {0} (it was removed or never added)")]
    NoSpring(usize),
    #[error("the body is not held: a static solve needs a fixed region or springs (fix_box) to remove the rigid motions")]
    Unconstrained,
    #[error("the step diverged (non-finite values after {iterations} CG iterations); reduce dt or the loads")]
    Diverged { iterations: usize },
    #[error("level {level} is outside [{min}, {max}]: choose a level between the adaptive min_level and the body's Nmax")]
    Level { level: u32, min: u32, max: u32 },
}

/// A region whose leaves are kept at one level.
#[derive(Debug, Clone, Copy)]
pub struct ForcedLevel {
    pub lo: [f64; 3],
    pub hi: [f64; 3],
    pub level: u32,
    /// Level of the leaves lying entirely inside the box, if different (a fixed box: its
    /// interior is all held, so it needs no resolution; only the leaves crossing its
    /// boundary keep `level`).
    pub interior: Option<u32>,
}

/// What one adaptation changed.
#[derive(Debug, Clone, Default)]
pub struct AdaptInfo {
    pub refined: usize,
    pub merged: usize,
    /// Largest change of any node's displacement caused by the switch (m).
    pub jump: f64,
    /// Merges were withdrawn because they would have moved a node by more than the tolerance.
    pub merges_withdrawn: bool,
    pub leaves: usize,
    pub dofs: usize,
    pub wall_time: f64,
}

/// What one step did.
#[derive(Debug, Clone, Default)]
pub struct AdaptiveStepInfo {
    pub iterations: usize,
    pub relative_residual: f64,
    pub converged: bool,
    pub dofs: usize,
    pub leaves: usize,
    /// Time in the solve (assembly of the system and multigrid set-up included), s.
    pub solve_time: f64,
    /// Time spent adapting (0 on steps without adaptation), s.
    pub adapt_time: f64,
    pub wall_time: f64,
    pub adapt: Option<AdaptInfo>,
}

#[derive(Debug, Clone)]
struct PointTie {
    fine_key: u64,
    t: [f64; 3],
    exp: Expansion,
}

#[derive(Debug, Clone)]
struct AdaptiveSpring {
    rest: [f64; 3],
    target: [f64; 3],
    stiffness: f64,
    tie: PointTie,
}

struct System {
    dt: f64,
    a: BlockSparseMatrix,
    levels: AdaptiveLevels,
    mg: Multigrid,
}

/// A body simulated on adaptive mechanical leaves.
pub struct AdaptiveSimulation {
    body: Arc<Body>,
    material: Material,
    params: AdaptParams,
    re: ReferenceElement,
    cache: CondensationCache,
    mesh: AdaptiveMesh,
    k: BlockSparseMatrix,
    m: Vec<[f64; 9]>,
    node_mass: Vec<f64>,
    fixed_boxes: Vec<([f64; 3], [f64; 3])>,
    fixed: Vec<bool>,
    forced: Vec<ForcedLevel>,
    /// Forced levels of the fixed boxes (checked before `forced`).
    held: Vec<ForcedLevel>,
    /// Finest-level regions around spring anchors (by spring id) and point forces.
    spring_regions: Vec<(usize, ForcedLevel)>,
    force_regions: Vec<ForcedLevel>,
    gravity: [f64; 3],
    springs: Vec<Option<AdaptiveSpring>>,
    forces: Vec<([f64; 3], PointTie)>,
    surface: Vec<PointTie>,
    u: Vec<f64>,
    v: Vec<f64>,
    dv: Vec<f64>,
    time: f64,
    steps: usize,
    system: Option<System>,
    pub cg: CgParams,
    pub multigrid: MultigridParams,
}

impl AdaptiveSimulation {
    /// Starts with every leaf at `params.min_level`.
    pub fn new(body: Arc<Body>, material: Material, params: AdaptParams) -> Result<Self, AdaptiveError> {
        material.validate()?;
        let nmax = body.max_level();
        check_params(&params, nmax)?;
        let leaves = LeafSet::uniform(&body.octree, params.min_level);
        let (lambda, mu) = material.lame();
        let mesh = AdaptiveMesh::new(leaves);
        let mut s = Self {
            re: ReferenceElement::new(lambda, mu),
            cache: CondensationCache::default(),
            k: BlockSparseMatrix::default(),
            m: Vec::new(),
            node_mass: Vec::new(),
            fixed_boxes: Vec::new(),
            fixed: Vec::new(),
            forced: Vec::new(),
            held: Vec::new(),
            spring_regions: Vec::new(),
            force_regions: Vec::new(),
            gravity: [0.0; 3],
            springs: Vec::new(),
            forces: Vec::new(),
            surface: Vec::new(),
            u: Vec::new(),
            v: Vec::new(),
            dv: Vec::new(),
            time: 0.0,
            steps: 0,
            system: None,
            cg: CgParams { tolerance: 1e-6, max_iterations: 500 },
            multigrid: MultigridParams::default(),
            body,
            material,
            params,
            mesh,
        };
        s.surface = s.body.embedding.points.iter().map(|p| s.tie_fine_point(p.cell, p.weights)).collect();
        s.install_mesh(s.mesh.clone(), None);
        Ok(s)
    }

    // ---------------------------------------------------------------- set-up

    fn tie_fine_point(&self, cell: u32, weights: [f64; 8]) -> PointTie {
        let fine_key = self.body.octree.levels[self.body.max_level() as usize].keys[cell as usize];
        let mut t = [0.0; 3];
        for a in 0..8 {
            let o = corner_offset(a);
            for x in 0..3 {
                t[x] += weights[a] * o[x] as f64;
            }
        }
        PointTie { fine_key, t, exp: Vec::new() }
    }

    fn tie_point(&self, p: [f64; 3]) -> PointTie {
        let e = embed_point(&self.body, p);
        self.tie_fine_point(e.cell, e.weights)
    }

    /// Installs a mesh: matrices, assembly, constraints and ties; `old` carries the state.
    fn install_mesh(&mut self, mesh: AdaptiveMesh, old: Option<(&AdaptiveMesh, &[f64], &[f64], &[f64])>) {
        let matrices: Vec<LeafMatrices> = mesh
            .leaves
            .leaves
            .iter()
            .map(|l| leaf_matrices(&self.body.octree, &self.re, self.material.density, self.body.root.size, l.level, l.key, self.params.coarse_material, &self.cache))
            .collect();
        let mut tt = Instant::now();
        trace("leaf matrices", &mut tt);
        let (k, m, node_mass) = crate::assembly::assemble_leaves(&mesh, &matrices, &self.re);
        trace("assembly", &mut tt);
        let n = 3 * mesh.free_count();
        let (u, v, dv) = match old {
            None => (vec![0.0; n], vec![0.0; n], vec![0.0; n]),
            Some((om, ou, ov, odv)) => {
                let mut out = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
                for i in 0..mesh.free_count() {
                    let e = om.expansion_at_or_near(mesh.free_node_coords(i));
                    for (j, w) in e {
                        for c in 0..3 {
                            out.0[3 * i + c] += w * ou[3 * j as usize + c];
                            out.1[3 * i + c] += w * ov[3 * j as usize + c];
                            out.2[3 * i + c] += w * odv[3 * j as usize + c];
                        }
                    }
                }
                out
            }
        };
        self.mesh = mesh;
        self.k = k;
        self.m = m;
        self.node_mass = node_mass;
        self.u = u;
        self.v = v;
        self.dv = dv;
        trace("transfer", &mut tt);
        self.refresh_ties();
        self.refresh_fixed();
        trace("ties", &mut tt);
        self.system = None;
    }

    fn refresh_ties(&mut self) {
        let mesh = &self.mesh;
        let tie = |t: &mut PointTie| t.exp = mesh.expansion_in_fine_cell(t.fine_key, t.t).expect("an active fine cell lies in a leaf");
        self.surface.iter_mut().for_each(tie);
        for s in self.springs.iter_mut().flatten() {
            tie(&mut s.tie);
        }
        for f in &mut self.forces {
            tie(&mut f.1);
        }
    }

    fn refresh_fixed(&mut self) {
        let h = self.body.cell_size(self.body.max_level());
        let o = self.body.root.origin;
        let mut fixed = vec![false; 3 * self.mesh.free_count()];
        for i in 0..self.mesh.free_count() {
            let p = self.mesh.free_node_position(i, o, h);
            if self.fixed_boxes.iter().any(|(lo, hi)| (0..3).all(|c| p[c] >= lo[c] && p[c] <= hi[c])) {
                fixed[3 * i..3 * i + 3].fill(true);
                for c in 0..3 {
                    self.u[3 * i + c] = 0.0;
                    self.v[3 * i + c] = 0.0;
                    self.dv[3 * i + c] = 0.0;
                }
            }
        }
        self.fixed = fixed;
        self.system = None;
    }

    /// Holds every node inside the box `[lo, hi]` (m) at its rest position, on this and
    /// every later leaf set.
    pub fn fix_box(&mut self, lo: [f64; 3], hi: [f64; 3]) -> Result<usize, AdaptiveError> {
        finite("box corner", lo)?;
        finite("box corner", hi)?;
        self.fixed_boxes.push((lo, hi));
        let level = self.params.fixed_level.unwrap_or(self.params.max_level.saturating_sub(1)).clamp(self.params.min_level, self.params.max_level);
        self.held.push(ForcedLevel { lo, hi, level, interior: Some(self.params.min_level) });
        self.refresh_fixed();
        self.settle();
        Ok(self.fixed.iter().filter(|&&f| f).count() / 3)
    }

    /// Adapts until the forced regions have their levels.
    fn settle(&mut self) {
        for _ in 0..=self.params.max_level {
            let a = self.adapt();
            if a.refined + a.merged == 0 {
                break;
            }
        }
    }

    /// The region around a load point kept at `max_level` (one min-level cell wide).
    fn load_region(&self, p: [f64; 3]) -> ForcedLevel {
        let r = 0.5 * self.body.cell_size(self.params.min_level);
        ForcedLevel { lo: std::array::from_fn(|c| p[c] - r), hi: std::array::from_fn(|c| p[c] + r), level: self.params.max_level, interior: None }
    }

    pub fn set_gravity(&mut self, g: [f64; 3]) -> Result<(), AdaptiveError> {
        finite("gravity", g)?;
        self.gravity = g;
        Ok(())
    }

    /// A spring of `stiffness` (N/m) from the material point at rest position `point` to
    /// `target` (m). Returns its id.
    pub fn add_spring(&mut self, point: [f64; 3], target: [f64; 3], stiffness: f64) -> Result<usize, AdaptiveError> {
        finite("spring point", point)?;
        finite("spring target", target)?;
        if !(stiffness.is_finite() && stiffness > 0.0) {
            return Err(AdaptiveError::Params(format!("spring stiffness must be finite and > 0 (got {stiffness})")));
        }
        let mut tie = self.tie_point(point);
        tie.exp = self.mesh.expansion_in_fine_cell(tie.fine_key, tie.t).expect("fine cell in a leaf");
        self.springs.push(Some(AdaptiveSpring { rest: point, target, stiffness, tie }));
        self.system = None;
        let id = self.springs.len() - 1;
        // Where the user pulls, the body is resolved at the finest level.
        let region = self.load_region(point);
        self.spring_regions.push((id, region));
        self.settle();
        Ok(id)
    }

    pub fn set_spring_target(&mut self, id: usize, target: [f64; 3]) -> Result<(), AdaptiveError> {
        finite("spring target", target)?;
        match self.springs.get_mut(id).and_then(|s| s.as_mut()) {
            Some(s) => {
                s.target = target;
                Ok(())
            }
            None => Err(AdaptiveError::NoSpring(id)),
        }
    }

    pub fn remove_spring(&mut self, id: usize) -> Result<(), AdaptiveError> {
        match self.springs.get_mut(id) {
            Some(s @ Some(_)) => {
                *s = None;
                self.system = None;
                self.spring_regions.retain(|r| r.0 != id);
                Ok(())
            }
            _ => Err(AdaptiveError::NoSpring(id)),
        }
    }

    /// A constant force (N) at the material point `point`.
    pub fn add_force(&mut self, point: [f64; 3], force: [f64; 3]) -> Result<(), AdaptiveError> {
        finite("force point", point)?;
        finite("force", force)?;
        let mut tie = self.tie_point(point);
        tie.exp = self.mesh.expansion_in_fine_cell(tie.fine_key, tie.t).expect("fine cell in a leaf");
        self.forces.push((force, tie));
        let region = self.load_region(point);
        self.force_regions.push(region);
        self.settle();
        Ok(())
    }

    /// Keeps the leaves meeting the box `[lo, hi]` at `level` (refined or merged to it).
    pub fn force_level(&mut self, lo: [f64; 3], hi: [f64; 3], level: u32) -> Result<AdaptInfo, AdaptiveError> {
        finite("box corner", lo)?;
        finite("box corner", hi)?;
        if level < self.params.min_level || level > self.params.max_level {
            return Err(AdaptiveError::Level { level, min: self.params.min_level, max: self.params.max_level });
        }
        self.forced.push(ForcedLevel { lo, hi, level, interior: None });
        // One level per adaptation: repeat until the region has reached its level.
        let mut total = self.adapt();
        for _ in 0..self.params.max_level {
            let more = self.adapt();
            if more.refined + more.merged == 0 {
                break;
            }
            total.refined += more.refined;
            total.merged += more.merged;
            total.jump = total.jump.max(more.jump);
            total.leaves = more.leaves;
            total.dofs = more.dofs;
            total.wall_time += more.wall_time;
        }
        Ok(total)
    }

    /// Forgets the regions given to [`force_level`](Self::force_level) (fixed boxes keep theirs).
    pub fn clear_forced_levels(&mut self) {
        self.forced.clear();
    }

    /// Replaces the leaves by every active cell of `level` (state carried over).
    pub fn set_uniform_level(&mut self, level: u32) -> Result<(), AdaptiveError> {
        if level > self.body.max_level() {
            return Err(AdaptiveError::Level { level, min: 0, max: self.body.max_level() });
        }
        let mesh = AdaptiveMesh::new(LeafSet::uniform(&self.body.octree, level));
        self.switch_to(mesh);
        Ok(())
    }

    fn switch_to(&mut self, mesh: AdaptiveMesh) {
        let old = std::mem::replace(&mut self.mesh, mesh.clone());
        let (u, v, dv) = (std::mem::take(&mut self.u), std::mem::take(&mut self.v), std::mem::take(&mut self.dv));
        self.install_mesh(mesh, Some((&old, &u, &v, &dv)));
    }

    // ---------------------------------------------------------------- queries

    pub fn body(&self) -> &Arc<Body> {
        &self.body
    }
    pub fn params(&self) -> &AdaptParams {
        &self.params
    }
    pub fn mesh(&self) -> &AdaptiveMesh {
        &self.mesh
    }
    pub fn dofs(&self) -> usize {
        3 * self.mesh.free_count()
    }
    pub fn time(&self) -> f64 {
        self.time
    }
    /// Displacements of the free nodes (3 per node, m).
    pub fn displacement(&self) -> &[f64] {
        &self.u
    }
    pub fn velocity(&self) -> &[f64] {
        &self.v
    }
    /// Rest positions of the free nodes (m).
    pub fn free_node_positions(&self) -> Vec<[f64; 3]> {
        let h = self.body.cell_size(self.body.max_level());
        (0..self.mesh.free_count()).map(|i| self.mesh.free_node_position(i, self.body.root.origin, h)).collect()
    }
    /// The leaves `(level, lower corner (m), size (m))`.
    pub fn leaves(&self) -> Vec<(u32, [f64; 3], f64)> {
        self.mesh
            .leaves
            .leaves
            .iter()
            .map(|l| {
                let h = self.body.cell_size(l.level);
                let c = unpack(l.key);
                (l.level, std::array::from_fn(|x| self.body.root.origin[x] + c[x] as f64 * h), h)
            })
            .collect()
    }
    /// Bytes held by the condensed-cell memo.
    pub fn condensation_bytes(&self) -> usize {
        self.cache.bytes()
    }

    fn eval(&self, tie: &PointTie, x: &[f64]) -> [f64; 3] {
        let mut s = [0.0; 3];
        for &(i, w) in &tie.exp {
            for c in 0..3 {
                s[c] += w * x[3 * i as usize + c];
            }
        }
        s
    }

    /// Displacement of each surface vertex (m).
    pub fn surface_displacement(&self) -> Vec<[f64; 3]> {
        self.surface.iter().map(|t| self.eval(t, &self.u)).collect()
    }

    /// Deformed surface vertices (m).
    pub fn deformed_surface(&self) -> Vec<[f64; 3]> {
        let d = self.surface_displacement();
        self.body.surface.vertices.iter().zip(d).map(|(p, d)| [p[0] + d[0], p[1] + d[1], p[2] + d[2]]).collect()
    }

    /// Displacement at material points given by rest position (m).
    pub fn probe(&self, points: &[[f64; 3]]) -> Vec<[f64; 3]> {
        points
            .iter()
            .map(|&p| {
                let mut t = self.tie_point(p);
                t.exp = self.mesh.expansion_in_fine_cell(t.fine_key, t.t).expect("fine cell in a leaf");
                self.eval(&t, &self.u)
            })
            .collect()
    }

    /// Per-leaf refinement indicator of the current state.
    pub fn indicators(&self) -> Vec<f64> {
        let n = 3 * self.mesh.node_keys.len();
        let (mut un, mut vn) = (vec![0.0; n], vec![0.0; n]);
        self.mesh.expand(&self.u, &mut un);
        self.mesh.expand(&self.v, &mut vn);
        leaf_indicators(&self.mesh, self.body.root.size, &un, &vn, self.params.rate_time)
    }

    // ---------------------------------------------------------------- loads and operators

    fn external_force(&self) -> Vec<f64> {
        let mut f = vec![0.0; self.u.len()];
        for (i, &m) in self.node_mass.iter().enumerate() {
            for c in 0..3 {
                f[3 * i + c] = m * self.gravity[c];
            }
        }
        for (force, tie) in &self.forces {
            for &(i, w) in &tie.exp {
                for c in 0..3 {
                    f[3 * i as usize + c] += w * force[c];
                }
            }
        }
        for s in self.springs.iter().flatten() {
            for &(i, w) in &s.tie.exp {
                for c in 0..3 {
                    f[3 * i as usize + c] += s.stiffness * w * (s.target[c] - s.rest[c]);
                }
            }
        }
        f
    }

    /// `y = (cm M + ck K) x + cs K_springs x`.
    fn apply(&self, cm: f64, ck: f64, cs: f64, x: &[f64], y: &mut [f64]) {
        self.k.apply_combined(&[(ck, &self.k.vals), (cm, &self.m)], x, y);
        if cs != 0.0 {
            for s in self.springs.iter().flatten() {
                let d = self.eval(&s.tie, x);
                for &(i, w) in &s.tie.exp {
                    for c in 0..3 {
                        y[3 * i as usize + c] += cs * s.stiffness * w * d[c];
                    }
                }
            }
        }
    }

    fn system_matrix(&self, cm: f64, ck: f64, cs: f64) -> BlockSparseMatrix {
        let mut a = self.k.clone();
        for (v, (kv, mv)) in a.vals.iter_mut().zip(self.k.vals.iter().zip(&self.m)) {
            for t in 0..9 {
                v[t] = ck * kv[t] + cm * mv[t];
            }
        }
        if cs != 0.0 {
            for s in self.springs.iter().flatten() {
                for &(i, wi) in &s.tie.exp {
                    for &(j, wj) in &s.tie.exp {
                        let b = a.block_index(i as usize, j as usize).expect("a spring's DOFs share a leaf");
                        for c in 0..3 {
                            a.vals[b as usize][4 * c] += cs * s.stiffness * wi * wj;
                        }
                    }
                }
            }
        }
        a
    }

    /// The multigrid of the current leaves for the system `(cm, ck, cs)`.
    fn build_system(&mut self, key: f64, cm: f64, ck: f64, cs: f64) {
        if self.system.as_ref().is_some_and(|s| s.dt == key) {
            return;
        }
        let a = self.system_matrix(cm, ck, cs);
        // Coarse levels clamp the leaves to successively coarser caps. Clamping only the
        // finest leaves of an adaptive set removes few DOFs, so a cap is skipped while a
        // level keeps more than 40 % of the DOFs above it (each level costs smoothing).
        let mut coarse: Vec<AdaptiveMesh> = Vec::new();
        let mut cap = self.mesh.leaves.finest_level();
        while cap > 1 && 3 * coarse.last().unwrap_or(&self.mesh).free_count() > self.multigrid.coarse_max_dofs {
            let above = coarse.last().unwrap_or(&self.mesh).free_count();
            let mut next = AdaptiveMesh::new(self.mesh.leaves.clamped(cap - 1));
            cap -= 1;
            while cap > 1 && next.free_count() as f64 > 0.4 * above as f64 && 3 * next.free_count() > self.multigrid.coarse_max_dofs {
                cap -= 1;
                next = AdaptiveMesh::new(self.mesh.leaves.clamped(cap));
            }
            coarse.push(next);
        }
        coarse.reverse();
        let mut meshes: Vec<&AdaptiveMesh> = coarse.iter().collect();
        meshes.push(&self.mesh);
        let mut tt = Instant::now();
        trace("coarse meshes", &mut tt);
        let levels = AdaptiveLevels::new(&meshes);
        let mg = Multigrid::new(LevelOperators::new(&levels, a.clone(), &self.fixed, &self.multigrid), self.multigrid);
        trace("multigrid", &mut tt);
        self.system = Some(System { dt: key, a, levels, mg });
    }

    /// Multigrid DOFs per level, coarse first (after a solve).
    pub fn multigrid_levels(&self) -> Vec<usize> {
        self.system.as_ref().map(|s| s.mg.operators().levels.iter().map(|l| 3 * l.a.n).collect()).unwrap_or_default()
    }

    fn solve(&mut self, key: f64, cm: f64, ck: f64, cs: f64, b: &[f64], x: &mut [f64]) -> crate::solver::cg::CgInfo {
        self.build_system(key, cm, ck, cs);
        let sys = self.system.as_mut().expect("built");
        let a = &sys.a;
        let mut apply = |p: &[f64], q: &mut [f64]| a.apply(p, q);
        pcg(&mut apply, &mut sys.mg.with(&sys.levels), b, x, &self.fixed, &self.cg, None)
    }

    // ---------------------------------------------------------------- solves

    /// One implicit Euler step of `dt` (s); adapts first every `params.interval` steps.
    pub fn step(&mut self, dt: f64) -> Result<AdaptiveStepInfo, AdaptiveError> {
        if !(dt.is_finite() && dt > 0.0) {
            return Err(AdaptiveError::TimeStep(dt));
        }
        rayon::scope(|_| self.step_on_pool(dt))
    }

    fn step_on_pool(&mut self, dt: f64) -> Result<AdaptiveStepInfo, AdaptiveError> {
        let t0 = Instant::now();
        let adapt = if self.params.interval > 0 && self.steps % self.params.interval == 0 { Some(self.adapt()) } else { None };
        let adapt_time = adapt.as_ref().map_or(0.0, |a| a.wall_time);
        let t1 = Instant::now();
        let (alpha, beta) = (self.material.rayleigh_stiffness, self.material.rayleigh_mass);
        let n = self.u.len();
        let f = self.external_force();
        let mut ku = vec![0.0; n];
        self.apply(0.0, 1.0, 1.0, &self.u, &mut ku);
        let mut dterm = vec![0.0; n];
        if alpha != 0.0 || beta != 0.0 {
            self.apply(beta, alpha, 0.0, &self.v, &mut dterm);
        }
        let rhs: Vec<f64> = (0..n).map(|i| dt * (f[i] - ku[i] - dterm[i])).collect();
        let mut dv = self.dv.clone();
        for i in 0..n {
            if self.fixed[i] {
                dv[i] = -self.u[i] / dt - self.v[i];
            }
        }
        let (cm, ck, cs) = (1.0 + dt * beta, dt * alpha + dt * dt, dt * dt);
        let info = self.solve(dt, cm, ck, cs, &rhs, &mut dv);
        if dv.iter().any(|x| !x.is_finite()) {
            return Err(AdaptiveError::Diverged { iterations: info.iterations });
        }
        for i in 0..n {
            self.v[i] += dv[i];
            self.u[i] += dt * self.v[i];
        }
        self.dv = dv;
        self.time += dt;
        self.steps += 1;
        Ok(AdaptiveStepInfo {
            iterations: info.iterations,
            relative_residual: info.relative_residual,
            converged: info.converged,
            dofs: self.dofs(),
            leaves: self.mesh.leaves.len(),
            solve_time: t1.elapsed().as_secs_f64(),
            adapt_time,
            wall_time: t0.elapsed().as_secs_f64(),
            adapt,
        })
    }

    /// Static equilibrium `(K + K_s) u = f` on the current leaves.
    pub fn solve_static(&mut self) -> Result<crate::solver::cg::CgInfo, AdaptiveError> {
        if !self.fixed.iter().any(|&f| f) && self.springs.iter().flatten().next().is_none() {
            return Err(AdaptiveError::Unconstrained);
        }
        rayon::scope(|_| {
            let f = self.external_force();
            let mut u = self.u.clone();
            let info = self.solve(-1.0, 0.0, 1.0, 1.0, &f, &mut u);
            if u.iter().any(|x| !x.is_finite()) {
                return Err(AdaptiveError::Diverged { iterations: info.iterations });
            }
            self.u = u;
            Ok(info)
        })
    }

    /// Static equilibrium by sparse Cholesky (faer) on the same system: the reference the
    /// multigrid-CG solve is checked against.
    pub fn solve_static_direct(&mut self) -> Result<(), AdaptiveError> {
        if !self.fixed.iter().any(|&f| f) && self.springs.iter().flatten().next().is_none() {
            return Err(AdaptiveError::Unconstrained);
        }
        let a = self.system_matrix(0.0, 1.0, 1.0);
        let trip = a.triplets(&[(1.0, &a.vals)]);
        let solver = crate::solver::direct::DirectSolver::new(a.n * 3, &trip, &self.fixed).map_err(|_| AdaptiveError::Unconstrained)?;
        let f = self.external_force();
        let mut u = vec![0.0; f.len()];
        let mut apply = |p: &[f64], q: &mut [f64]| a.apply(p, q);
        solver.solve(&mut apply, &f, &mut u, &self.fixed);
        self.u = u;
        Ok(())
    }

    /// `z = B r` with the multigrid of the static system (for tests of its symmetry).
    #[doc(hidden)]
    pub fn apply_static_preconditioner(&mut self, r: &[f64]) -> Vec<f64> {
        use crate::solver::cg::Preconditioner;
        self.build_system(-1.0, 0.0, 1.0, 1.0);
        let mut z = vec![0.0; r.len()];
        let sys = self.system.as_mut().expect("built");
        sys.mg.with(&sys.levels).apply(r, &mut z);
        z
    }

    /// The fixed mask of the free DOFs (3 per node).
    pub fn fixed_mask(&self) -> &[bool] {
        &self.fixed
    }

    /// Kinetic and elastic energy (J).
    pub fn energies(&self) -> [f64; 2] {
        let n = self.u.len();
        let mut y = vec![0.0; n];
        self.apply(1.0, 0.0, 0.0, &self.v, &mut y);
        let kin = 0.5 * crate::solver::cg::dot(&self.v, &y);
        self.apply(0.0, 1.0, 0.0, &self.u, &mut y);
        [kin, 0.5 * crate::solver::cg::dot(&self.u, &y)]
    }

    // ---------------------------------------------------------------- adaptation

    /// Refines and merges leaves by the indicator (and the forced regions), carrying the
    /// state over. Refinement keeps the field exactly; merges are made only where they move
    /// no node by more than `coarsen_tolerance` (forced merges excepted).
    pub fn adapt(&mut self) -> AdaptInfo {
        let t0 = Instant::now();
        let p = self.params;
        let nmax = self.body.max_level();
        let octree = &self.body.octree;
        let mesh = &self.mesh;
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
            self.held
                .iter()
                .rev()
                .find(meets)
                .map(level_in)
                .or_else(|| self.spring_regions.iter().map(|r| &r.1).chain(&self.force_regions).filter(meets).map(|f| f.level).max())
                .or_else(|| self.forced.iter().rev().find(meets).map(level_in))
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
                    let w = crate::fem::hex8::trilinear_weights(t);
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
        let mut tt = Instant::now();
        let mut new_mesh = AdaptiveMesh::new(LeafSet::new(nmax, leaves));
        trace("mesh", &mut tt);
        let mut jump = self.jump_to(&new_mesh, &un);
        let (mut nr, mut nm) = (nr, nm);
        if jump > p.coarsen_tolerance && free_merges > 0 {
            let (leaves, r2, m2) = build(false);
            new_mesh = AdaptiveMesh::new(LeafSet::new(nmax, leaves));
            jump = self.jump_to(&new_mesh, &un);
            nr = r2;
            nm = m2;
            info.merges_withdrawn = true;
        }
        trace("jump", &mut tt);
        self.switch_to(new_mesh);
        info.refined = nr;
        info.merged = nm;
        info.jump = jump;
        info.leaves = self.mesh.leaves.len();
        info.dofs = self.dofs();
        info.wall_time = t0.elapsed().as_secs_f64();
        info
    }

    /// Largest change of any current node's value if the state moved to `new`.
    fn jump_to(&self, new: &AdaptiveMesh, un: &[f64]) -> f64 {
        use rayon::prelude::*;
        let old = &self.mesh;
        // New free values by evaluation of the old field, then the new field at old nodes.
        let nu: Vec<[f64; 3]> = (0..new.free_count())
            .into_par_iter()
            .map(|i| {
                let e = old.expansion_at_or_near(new.free_node_coords(i));
                let mut s = [0.0; 3];
                for (j, w) in e {
                    for c in 0..3 {
                        s[c] += w * self.u[3 * j as usize + c];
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
}

/// `OCTOFLEX_TRACE_ADAPT=1` prints the time of each adaptation stage (for profiling).
fn trace(stage: &str, t: &mut Instant) {
    static ON: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    if *ON.get_or_init(|| std::env::var_os("OCTOFLEX_TRACE_ADAPT").is_some()) {
        eprintln!("adapt {stage}: {:.1} ms", 1e3 * t.elapsed().as_secs_f64());
    }
    *t = Instant::now();
}

fn finite(what: &'static str, v: [f64; 3]) -> Result<(), AdaptiveError> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(AdaptiveError::NonFinite { what, value: v })
    }
}

fn check_params(p: &AdaptParams, nmax: u32) -> Result<(), AdaptiveError> {
    if p.fixed_level.is_some_and(|l| l > nmax) {
        return Err(AdaptiveError::Params(format!("fixed_level must be ≤ Nmax = {nmax}")));
    }
    if p.min_level > p.max_level || p.max_level > nmax {
        return Err(AdaptiveError::Params(format!("need min_level ≤ max_level ≤ Nmax = {nmax} (got {} and {})", p.min_level, p.max_level)));
    }
    if !(p.refine_strain > 0.0 && p.coarsen_strain >= 0.0 && p.coarsen_strain < p.refine_strain) {
        return Err(AdaptiveError::Params(format!(
            "need 0 ≤ coarsen_strain < refine_strain (got {} and {}): the gap is the hysteresis, e.g. 0.0025 and 0.01",
            p.coarsen_strain, p.refine_strain
        )));
    }
    for (name, v) in [("rate_time", p.rate_time), ("coarsen_tolerance", p.coarsen_tolerance), ("min_change_fraction", p.min_change_fraction)] {
        if !(v.is_finite() && v >= 0.0) {
            return Err(AdaptiveError::Params(format!("{name} must be finite and ≥ 0 (got {v})")));
        }
    }
    Ok(())
}
