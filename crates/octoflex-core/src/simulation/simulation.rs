//! [`Simulation`]: a body, a material, constraints and loads, and the state `(u, v, t)`,
//! on a [`Discretization`] (every fine cell, or adaptive mechanical leaves).
//!
//! Static: `K u = f` (springs included). Dynamic: `M ü + D u̇ + K u = f` with
//! `D = α K + β M`, implicit Euler in Baraff–Witkin form
//! `(M + h D + h² K) Δv = h (f − K u − D v)`, `v ← v + Δv`, `u ← u + h v`,
//! CG started from the energy-optimal combination of the last steps' `Δv`
//! ([`SolverParams::warm_start_history`], [`SolutionHistory`]).
//!
//! The `impl Simulation` is split by stage over this module's files: set-up, constraints
//! and loads here; the operators and the CG in `operators.rs`; solves, steps and outputs in
//! `solve.rs`; the nonlinear laws in `nonlinear/`; the adaptive leaves in `adaptivity/`;
//! save and restore in `snapshot.rs`.

use super::adaptivity::AdaptiveState;
use super::constraints::{Constraints, FixRule};
use super::error::SimulationError;
use super::info::{MemoryInfo, SolverParams, MAX_SUBSTEP_DEPTH, MAX_WARM_START_HISTORY};
use super::loads::{Anchor, PointLoad, Spring, SpringId};
use super::nonlinear::{Linearization, NewtonParams, TangentPreconditioner};
use super::operators::MultilevelCache;
use crate::assembly::cell_materials::CellMaterials;
use crate::assembly::coarse_material::LeafMatrices;
use crate::assembly::{LazyOperators, LeafOperator, MatrixFreeParams};
use crate::discretization::{Discretization, LevelSpaces, Tie};
use crate::fem::{Law, Material};
use crate::body::embedding::embed_point;
use crate::body::Body;
use crate::solver::multigrid::MultigridParams;
use crate::solver::warm_start::SolutionHistory;
use crate::body::SurfaceLevels;
use std::sync::{Arc, OnceLock};

/// A deformable body in a scene.
pub struct Simulation {
    pub(super) body: Arc<Body>,
    pub(super) disc: Discretization,
    /// The default material (and the law's damping).
    pub(super) material: Material,
    /// Materials of labels of the body, `(label value, material)` (see `materials.rs`).
    pub(super) regions: Vec<(i64, Material)>,
    /// The materials of the cells (one, the default, without regions).
    pub(super) cell_materials: Arc<CellMaterials>,
    /// Per-cell matrices of adaptive leaves (empty on the uniform level).
    pub(super) cell_matrices: Vec<LeafMatrices>,
    pub(super) ops: LazyOperators,
    /// Matrix-free `a K + b M` of the cells (the fast path of every CG iteration).
    pub(super) matrix_free: LeafOperator,
    pub(super) constraints: Constraints,
    /// How the constraints were made (applied again when the leaves change).
    pub(super) fix_rules: Vec<FixRule>,
    pub(super) gravity: [f64; 3],
    pub(super) point_loads: Vec<PointLoad>,
    pub(super) springs: Vec<Option<Spring>>,
    pub solver: SolverParams,
    pub(super) u: Vec<f64>,
    pub(super) v: Vec<f64>,
    pub(super) time: f64,
    pub(super) last_dv: Vec<f64>,
    /// Earlier steps' velocity changes (free parts), the latest first, at most
    /// `solver.warm_start_history`.
    pub(super) dv_history: SolutionHistory,
    /// Bumped whenever the system matrix changes (constraints, springs, material, leaves).
    pub(super) system_version: u64,
    pub(super) multilevel: Option<MultilevelCache>,
    /// The multigrid's level spaces of the current discretization (built on demand) and
    /// the coarsest size they were built for.
    pub(super) levels: Option<(usize, LevelSpaces)>,
    /// Parameters of the multilevel preconditioners.
    pub multigrid: MultigridParams,
    /// Constitutive law and its current linearisation (see `nonlinear/`).
    pub(super) law: Law,
    pub(super) lin: Option<Linearization>,
    pub(super) lin_version: u64,
    /// Corotational law on adaptive leaves: the step (divided by
    /// `LAGGED_TANGENT_STEPS`) and the cell rotations the multigrid's hierarchy was last
    /// built from (saved, so that a restored run builds the same preconditioner).
    pub(super) tangent_epoch: Option<(u64, Vec<[f64; 9]>)>,
    pub(super) tangent_preconditioner: TangentPreconditioner,
    pub(super) newton: NewtonParams,
    /// Inside a Newton solve (see [`TangentPreconditioner::Corotated`]).
    pub(super) in_newton: bool,
    /// Adaptive mechanical leaves (`None`: every leaf at the finest level).
    pub(super) adaptive: Option<AdaptiveState>,
    /// The rendering level's per-body precomputation (N_Rend), built at the first
    /// surface-for-a-camera and shared with the [`StateView`](super::StateView)s.
    pub(super) surface_levels: Arc<OnceLock<SurfaceLevels>>,
    /// Obstacles and what contact keeps between steps (see `contact_hooks.rs`).
    pub(super) contact: crate::contact::ContactSet,
    /// The contact rows of the contact solve in progress (added to the CG's operator).
    pub(super) contact_op: Option<crate::contact::ContactOperator>,
}

impl Simulation {
    /// A simulation on the uniform level (every active fine cell), corotational law,
    /// multigrid basis; see [`set_adaptive`](Self::set_adaptive) for adaptive leaves.
    pub fn new(body: Arc<Body>, material: Material) -> Result<Self, SimulationError> {
        material.validate()?;
        let disc = Discretization::uniform(body.clone());
        let ops = LazyOperators::new(&disc, std::slice::from_ref(&material), Arc::new(Vec::new()));
        let matrix_free = LeafOperator::new(&disc, std::slice::from_ref(&material), &[], &MatrixFreeParams::default());
        let n = disc.dof_nodes();
        Ok(Self {
            material,
            regions: Vec::new(),
            cell_materials: Arc::new(CellMaterials::single(material)),
            cell_matrices: Vec::new(),
            ops,
            matrix_free,
            constraints: Constraints::new(n),
            fix_rules: Vec::new(),
            gravity: [0.0; 3],
            point_loads: Vec::new(),
            springs: Vec::new(),
            solver: SolverParams::default(),
            u: vec![0.0; 3 * n],
            v: vec![0.0; 3 * n],
            time: 0.0,
            last_dv: vec![0.0; 3 * n],
            dv_history: SolutionHistory::new(SolverParams::default().warm_start_history),
            system_version: 0,
            multilevel: None,
            levels: None,
            multigrid: MultigridParams::default(),
            law: Law::Corotational,
            lin: None,
            lin_version: 0,
            tangent_epoch: None,
            // The fastest at equal accuracy on the liver (see docs/large-deformations.md).
            tangent_preconditioner: TangentPreconditioner::Corotated,
            newton: NewtonParams::default(),
            in_newton: false,
            adaptive: None,
            surface_levels: Arc::new(OnceLock::new()),
            contact: Default::default(),
            contact_op: None,
            disc,
            body,
        })
    }

    pub fn body(&self) -> &Arc<Body> {
        &self.body
    }
    /// The mechanical discretization (uniform or adaptive leaves).
    pub fn discretization(&self) -> &Discretization {
        &self.disc
    }
    pub fn material(&self) -> &Material {
        &self.material
    }
    /// The node masses and incidence; [`LazyOperators::assembled`] assembles `K` and `M`.
    pub fn operators(&self) -> &LazyOperators {
        &self.ops
    }
    /// Bytes held by the matrix-free operator.
    pub fn matrix_free_bytes(&self) -> usize {
        self.matrix_free.bytes()
    }
    /// Bytes held, by part. The preconditioner is built at the first solve: measure after
    /// a step for what a running simulation holds.
    pub fn memory(&self) -> MemoryInfo {
        let f64s = |n: usize| 8 * n;
        let linearization = self.lin.as_ref().map_or(0, |l| {
            72 * (l.rotations.len() + l.node_rotations.len() + l.tangent.as_ref().map_or(0, |t| t.len())) + f64s(l.force.len() + l.strain.len())
        });
        let history: usize = self.dv_history.solutions().iter().map(|h| h.len()).sum();
        let state = f64s(self.u.len() + self.v.len() + self.last_dv.len() + history + self.constraints.prescribed.len()) + self.constraints.fixed.len();
        MemoryInfo {
            body: self.body.memory_bytes(),
            discretization: self.disc.bytes() + self.materials_bytes(),
            operators: self.ops.bytes(),
            matrix_free: self.matrix_free.bytes(),
            preconditioner: self.preconditioner_bytes(),
            linearization,
            state,
            fine_cells: self.body.octree.fine_cells(),
        }
    }
    pub fn constraints(&self) -> &Constraints {
        &self.constraints
    }
    /// Displacement of the DOF nodes (3 per node, m).
    pub fn displacement(&self) -> &[f64] {
        &self.u
    }
    pub fn velocity(&self) -> &[f64] {
        &self.v
    }
    pub fn time(&self) -> f64 {
        self.time
    }
    pub fn dofs(&self) -> usize {
        self.u.len()
    }

    /// Rest position of DOF node `i` (m).
    pub fn node_position(&self, i: usize) -> [f64; 3] {
        self.disc.dof_position(i)
    }

    /// Replaces the (default) material (re-assembles the operators; the regions keep theirs,
    /// and take its damping).
    pub fn set_material(&mut self, material: Material) -> Result<(), SimulationError> {
        material.validate()?;
        super::materials::check_regions(&self.body, &material, &self.regions)?;
        self.material = material;
        self.cell_materials = Arc::new(CellMaterials::new(&self.body, material, &self.regions));
        if let Some(a) = self.adaptive.as_mut() {
            // (The condensed cells are the old material's.)
            a.cache = crate::assembly::coarse_material::CondensationCache::default();
        }
        self.rebuild_operators();
        Ok(())
    }

    /// Rebuilds the per-cell matrices, the assembled and matrix-free operators and the node
    /// masses for the current discretization and materials.
    pub(super) fn rebuild_operators(&mut self) {
        self.cell_matrices = match &self.adaptive {
            Some(a) => a.cell_matrices(&self.disc, &self.cell_materials, self.law),
            None if !self.disc.is_uniform() => super::materials::fine_leaf_matrices(&self.disc, &self.cell_materials),
            None => Vec::new(),
        };
        let materials = &self.cell_materials.materials;
        self.ops = LazyOperators::new(&self.disc, materials, Arc::new(self.cell_matrices.clone()));
        self.matrix_free = LeafOperator::new(&self.disc, materials, &self.cell_matrices, &MatrixFreeParams::default());
        self.system_version += 1;
        self.multilevel = None;
        self.lin = None;
        self.tangent_epoch = None;
    }

    /// Sets the multilevel preconditioners' parameters (checked; the cached one is
    /// dropped). `multigrid` is a public field too, for the parameters not checked here.
    pub fn set_multigrid(&mut self, params: MultigridParams) -> Result<(), SimulationError> {
        let p = &params;
        if p.smoother_degree == 0 || !(p.smoothing_range > 0.0 && p.smoothing_range < 1.0) {
            return Err(SimulationError::MultigridParams(format!("smoother_degree must be >= 1 and 0 < smoothing_range < 1 (got {}, {})", p.smoother_degree, p.smoothing_range)));
        }
        if p.first_coarse_cycles > 2 {
            return Err(SimulationError::MultigridParams(format!(
                "first_coarse_cycles must be 1 (V-cycle), 2 (W-cycle on the first coarse level) or 0 (the default, 2), got {}",
                p.first_coarse_cycles
            )));
        }
        if !(p.local_smoothing_strain >= 0.0) {
            return Err(SimulationError::MultigridParams(format!(
                "local_smoothing_strain must be >= 0 (a strain such as 0.7, the default; inf for none), got {}",
                p.local_smoothing_strain
            )));
        }
        self.multigrid = params;
        self.invalidate_preconditioner();
        Ok(())
    }

    pub fn set_solver(&mut self, params: SolverParams) -> Result<(), SimulationError> {
        if !(params.tolerance.is_finite() && params.tolerance >= 0.0) || params.max_iterations == 0 {
            return Err(SimulationError::SolverParams { tolerance: params.tolerance, max_iterations: params.max_iterations });
        }
        if params.max_substep_depth > MAX_SUBSTEP_DEPTH
            || !(params.retry_residual > 0.0 && !params.retry_residual.is_nan())
            || !(params.max_inverted_fraction > 0.0 && params.max_inverted_fraction.is_finite())
        {
            return Err(SimulationError::SubstepParams {
                depth: params.max_substep_depth,
                max: MAX_SUBSTEP_DEPTH,
                retry_residual: params.retry_residual,
                max_inverted_fraction: params.max_inverted_fraction,
            });
        }
        if params.warm_start_history > MAX_WARM_START_HISTORY {
            return Err(SimulationError::WarmStartHistory { got: params.warm_start_history, max: MAX_WARM_START_HISTORY });
        }
        self.solver = params;
        self.sync_history_capacity();
        Ok(())
    }

    /// Sets the state (both `3 n` long, `n` DOF nodes).
    pub fn set_state(&mut self, u: &[f64], v: &[f64], time: f64) -> Result<(), SimulationError> {
        check_finite("displacement", u)?;
        check_finite("velocity", v)?;
        check_finite("time", &[time])?;
        for (what, x) in [("displacement", u), ("velocity", v)] {
            if x.len() != self.u.len() {
                return Err(SimulationError::StateLength { what, expected: self.u.len(), got: x.len() });
            }
        }
        self.u.copy_from_slice(u);
        self.v.copy_from_slice(v);
        self.time = time;
        self.last_dv.iter_mut().for_each(|x| *x = 0.0);
        self.dv_history.clear();
        self.lin = None;
        Ok(())
    }

    /// The initial guess of the next step's CG (the last step's velocity change; with
    /// a history ([`SolverParams::warm_start_history`]) the first of
    /// [`warm_start_history`](Self::warm_start_history)). Part of the state with the
    /// history: restoring both makes a resumed run bit-for-bit identical.
    pub fn warm_start(&self) -> &[f64] {
        &self.last_dv
    }

    /// The earlier steps' velocity changes the next step's CG start combines, the latest
    /// first (empty after [`set_state`](Self::set_state) or with a history of 0).
    pub fn warm_start_history(&self) -> &[Vec<f64>] {
        self.dv_history.solutions()
    }

    /// Sizes the history for [`SolverParams::warm_start_history`] (`solver` is a public
    /// field, so this also runs at every step).
    pub(super) fn sync_history_capacity(&mut self) {
        let k = self.solver.warm_start_history;
        if k != self.dv_history.capacity() {
            self.dv_history.set_capacity(k);
        }
    }

    /// Sets the next step's CG initial guess (`3 n` values; [`set_state`](Self::set_state)
    /// zeroes it). With a history ([`SolverParams::warm_start_history`]) it becomes the
    /// whole history: the step starts from its energy-optimal multiple.
    pub fn set_warm_start(&mut self, w: &[f64]) -> Result<(), SimulationError> {
        check_finite("warm start", w)?;
        if w.len() != self.last_dv.len() {
            return Err(SimulationError::StateLength { what: "warm start", expected: self.last_dv.len(), got: w.len() });
        }
        self.last_dv.copy_from_slice(w);
        self.sync_history_capacity();
        self.dv_history.clear();
        self.dv_history.push(w, &self.constraints.fixed);
        Ok(())
    }

    /// Zero displacement and velocity, time 0.
    pub fn reset(&mut self) {
        self.u.iter_mut().for_each(|x| *x = 0.0);
        self.v.iter_mut().for_each(|x| *x = 0.0);
        self.last_dv.iter_mut().for_each(|x| *x = 0.0);
        self.dv_history.clear();
        self.time = 0.0;
        self.lin = None;
        self.apply_prescribed_state();
    }

    // ---------------------------------------------------------------- constraints

    /// Fixes selected axes of DOF nodes at zero (or `value`) displacement.
    pub fn fix_nodes(&mut self, nodes: &[usize], axes: [bool; 3], value: [f64; 3]) -> Result<(), SimulationError> {
        let n = self.disc.dof_nodes();
        check_finite("prescribed displacement", &value)?;
        for &i in nodes {
            if i >= n {
                return Err(SimulationError::NodeIndex { index: i, nodes: n });
            }
        }
        let keys = self.disc.corner_keys();
        let mut keys: Vec<u64> = nodes.iter().map(|&i| keys[self.disc.dof_corner(i)]).collect();
        keys.sort_unstable();
        keys.dedup();
        self.fix_rules.push(FixRule::Keys { keys, axes, value });
        self.fix_indices(nodes, axes, value);
        Ok(())
    }

    /// Fixes the selected axes of every DOF node in the closed box `[lo, hi]` (m) at
    /// zero (or `value`) displacement, on these and on any later leaves. Returns the
    /// number of nodes it fixed; a box holding no node is
    /// [`SimulationError::EmptyFixedBox`] unless `allow_empty`.
    pub fn fix_box(&mut self, lo: [f64; 3], hi: [f64; 3], axes: [bool; 3], value: [f64; 3], allow_empty: bool) -> Result<usize, SimulationError> {
        check_finite("fixed box corner", &lo)?;
        check_finite("fixed box corner", &hi)?;
        check_finite("prescribed displacement", &value)?;
        let nodes = self.nodes_in_box(lo, hi);
        if nodes.is_empty() {
            if allow_empty {
                return Ok(0);
            }
            return Err(SimulationError::EmptyFixedBox { lo, hi, spacing: self.body.cell_size(self.body.max_level()) });
        }
        self.fix_rules.push(FixRule::Box { lo, hi, axes, value });
        self.fix_indices(&nodes, axes, value);
        if self.adaptive.is_some() {
            self.hold_box(lo, hi);
        }
        Ok(self.nodes_in_box(lo, hi).len())
    }

    fn fix_indices(&mut self, nodes: &[usize], axes: [bool; 3], value: [f64; 3]) {
        self.system_version += 1;
        for &i in nodes {
            self.constraints.fix(i, axes, value);
            for c in 0..3 {
                if axes[c] {
                    self.u[3 * i + c] = value[c];
                    self.v[3 * i + c] = 0.0;
                }
            }
        }
    }

    /// Makes the constraints of the current DOF nodes from the rules (after the leaves
    /// changed), with the prescribed values in the state.
    pub(super) fn apply_fix_rules(&mut self) {
        self.constraints = Constraints::new(self.disc.dof_nodes());
        for rule in self.fix_rules.clone() {
            match rule {
                FixRule::Box { lo, hi, axes, value } => {
                    let nodes = self.nodes_in_box(lo, hi);
                    self.fix_indices(&nodes, axes, value);
                }
                FixRule::Keys { keys, axes, value } => {
                    let all = self.disc.corner_keys();
                    let nodes: Vec<usize> = (0..self.disc.dof_nodes()).filter(|&i| keys.binary_search(&all[self.disc.dof_corner(i)]).is_ok()).collect();
                    self.fix_indices(&nodes, axes, value);
                }
                FixRule::Surface { vertices, axes } => {
                    if let Ok(nodes) = self.nodes_of_surface_vertices(&vertices) {
                        self.fix_indices(&nodes, axes, [0.0; 3]);
                    }
                }
            }
        }
    }

    /// Prescribed displacements into the state (fixed DOFs at rest velocity).
    fn apply_prescribed_state(&mut self) {
        for i in 0..self.u.len() {
            if self.constraints.fixed[i] {
                self.u[i] = self.constraints.prescribed[i];
                self.v[i] = 0.0;
            }
        }
    }

    /// DOF nodes whose rest position lies in the closed box `[lo, hi]` (with a relative
    /// tolerance of 1e-9 of the fine cell size).
    pub fn nodes_in_box(&self, lo: [f64; 3], hi: [f64; 3]) -> Vec<usize> {
        let tol = 1e-9 * self.body.cell_size(self.body.max_level());
        (0..self.disc.dof_nodes())
            .filter(|&i| {
                let p = self.disc.dof_position(i);
                (0..3).all(|c| p[c] >= lo[c] - tol && p[c] <= hi[c] + tol)
            })
            .collect()
    }

    /// The DOF nodes the given surface vertices are tied to (non-zero weights).
    pub fn nodes_of_surface_vertices(&self, vertices: &[usize]) -> Result<Vec<usize>, SimulationError> {
        let pts = &self.body.embedding.points;
        let mut out = Vec::new();
        for &s in vertices {
            let p = pts.get(s).ok_or(SimulationError::SurfaceIndex { index: s, count: pts.len() })?;
            let tie = Anchor::of(p).tie(&self.disc);
            out.extend(tie.entries.iter().filter(|e| e.1 > 1e-12).map(|e| e.0 as usize));
        }
        out.sort_unstable();
        out.dedup();
        Ok(out)
    }

    /// Fixes the selected axes of the DOF nodes tied to the given surface vertices (on
    /// these and on any later leaves). Returns the number of nodes.
    pub fn fix_surface_vertices(&mut self, vertices: &[usize], axes: [bool; 3]) -> Result<usize, SimulationError> {
        let nodes = self.nodes_of_surface_vertices(vertices)?;
        self.fix_rules.push(FixRule::Surface { vertices: vertices.to_vec(), axes });
        self.fix_indices(&nodes, axes, [0.0; 3]);
        Ok(nodes.len())
    }

    pub fn clear_constraints(&mut self) {
        self.system_version += 1;
        self.constraints.clear();
        self.fix_rules.clear();
        if let Some(a) = self.adaptive.as_mut() {
            a.held.clear();
        }
    }

    // ---------------------------------------------------------------- loads

    pub fn set_gravity(&mut self, g: [f64; 3]) -> Result<(), SimulationError> {
        check_finite("gravity", &g)?;
        self.gravity = g;
        Ok(())
    }

    pub fn gravity(&self) -> [f64; 3] {
        self.gravity
    }

    /// The anchor of a point of the body (at most two fine cells from an active one).
    fn anchor_checked(&self, p: [f64; 3]) -> Result<Anchor, SimulationError> {
        check_finite("point", &p)?;
        let e = embed_point(&self.body, p);
        let limit = 2.0 * self.body.cell_size(self.body.max_level());
        if e.distance > limit {
            return Err(SimulationError::OutsideBody { point: p, distance: e.distance, limit });
        }
        Ok(Anchor::of(&e))
    }

    fn surface_anchor(&self, vertex: usize) -> Result<Anchor, SimulationError> {
        let pts = &self.body.embedding.points;
        pts.get(vertex).map(Anchor::of).ok_or(SimulationError::SurfaceIndex { index: vertex, count: pts.len() })
    }

    /// The tie of a material point (rest position, m) on the current leaves.
    pub fn tie_point(&self, p: [f64; 3]) -> Result<Tie, SimulationError> {
        Ok(self.anchor_checked(p)?.tie(&self.disc))
    }

    /// Adds a constant force (N) at a point of the body.
    pub fn add_force(&mut self, point: [f64; 3], force: [f64; 3]) -> Result<(), SimulationError> {
        check_finite("force", &force)?;
        let anchor = self.anchor_checked(point)?;
        self.push_force(anchor, force, point);
        Ok(())
    }

    /// Adds a force (N) at a surface vertex.
    pub fn add_surface_force(&mut self, vertex: usize, force: [f64; 3]) -> Result<(), SimulationError> {
        check_finite("force", &force)?;
        let anchor = self.surface_anchor(vertex)?;
        self.push_force(anchor, force, self.body.surface.vertices[vertex]);
        Ok(())
    }

    fn push_force(&mut self, anchor: Anchor, force: [f64; 3], at: [f64; 3]) {
        self.point_loads.push(PointLoad { anchor, tie: anchor.tie(&self.disc), force });
        if self.adaptive.is_some() {
            self.resolve_load(at, None);
        }
    }

    pub fn clear_forces(&mut self) {
        self.point_loads.clear();
        if let Some(a) = self.adaptive.as_mut() {
            a.force_regions.clear();
        }
    }

    /// Adds a spring from a material point (rest position) to a target.
    pub fn add_spring(&mut self, point: [f64; 3], target: [f64; 3], stiffness: f64) -> Result<SpringId, SimulationError> {
        if !(stiffness.is_finite() && stiffness > 0.0) {
            return Err(SimulationError::SpringStiffness(stiffness));
        }
        check_finite("spring target", &target)?;
        let anchor = self.anchor_checked(point)?;
        Ok(self.push_spring(anchor, point, target, stiffness))
    }

    /// Adds a spring from a surface vertex to a target.
    pub fn add_surface_spring(&mut self, vertex: usize, target: [f64; 3], stiffness: f64) -> Result<SpringId, SimulationError> {
        let anchor = self.surface_anchor(vertex)?;
        if !(stiffness.is_finite() && stiffness > 0.0) {
            return Err(SimulationError::SpringStiffness(stiffness));
        }
        check_finite("spring target", &target)?;
        let rest = self.body.surface.vertices[vertex];
        Ok(self.push_spring(anchor, rest, target, stiffness))
    }

    fn push_spring(&mut self, anchor: Anchor, rest: [f64; 3], target: [f64; 3], stiffness: f64) -> SpringId {
        self.springs.push(Some(Spring { anchor, tie: anchor.tie(&self.disc), rest, target, stiffness }));
        self.system_version += 1;
        let id = self.springs.len() - 1;
        if self.adaptive.is_some() {
            self.resolve_load(rest, Some(id));
        }
        id
    }

    pub fn set_spring_target(&mut self, id: SpringId, target: [f64; 3]) -> Result<(), SimulationError> {
        check_finite("spring target", &target)?;
        match self.springs.get_mut(id) {
            Some(Some(s)) => {
                s.target = target;
                Ok(())
            }
            _ => Err(SimulationError::NoSpring(id)),
        }
    }

    pub fn remove_spring(&mut self, id: SpringId) -> Result<(), SimulationError> {
        match self.springs.get_mut(id) {
            Some(s @ Some(_)) => {
                *s = None;
                self.system_version += 1;
                if let Some(a) = self.adaptive.as_mut() {
                    a.spring_regions.retain(|r| r.0 != id);
                }
                Ok(())
            }
            _ => Err(SimulationError::NoSpring(id)),
        }
    }

    /// Current anchor position of a spring.
    pub fn spring_anchor(&self, id: SpringId) -> Result<[f64; 3], SimulationError> {
        match self.springs.get(id) {
            Some(Some(s)) => Ok(s.anchor_position(&self.u)),
            _ => Err(SimulationError::NoSpring(id)),
        }
    }

    /// Ties every load again (after the leaves changed).
    pub(super) fn retie_loads(&mut self) {
        for s in self.springs.iter_mut().flatten() {
            s.tie = s.anchor.tie(&self.disc);
        }
        for p in &mut self.point_loads {
            p.tie = p.anchor.tie(&self.disc);
        }
    }

    /// Total external force vector (gravity, point loads, constant spring parts).
    pub fn external_force(&self) -> Vec<f64> {
        let mut f = vec![0.0; self.u.len()];
        for (i, &m) in self.ops.node_mass.iter().enumerate() {
            for c in 0..3 {
                f[3 * i + c] = m * self.gravity[c];
            }
        }
        for pl in &self.point_loads {
            pl.tie.scatter_add(1.0, pl.force, &mut f);
        }
        for s in self.springs.iter().flatten() {
            s.add_constant_force(&mut f);
        }
        f
    }

    /// Total mass `Σ fill ρ h³` (kg).
    pub fn total_mass(&self) -> f64 {
        self.ops.node_mass.iter().sum()
    }

    /// Mass carried by each DOF node (kg; gravity per unit acceleration).
    pub fn node_masses(&self) -> &[f64] {
        &self.ops.node_mass
    }
}

pub(super) fn check_finite(what: &'static str, v: &[f64]) -> Result<(), SimulationError> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(SimulationError::NonFinite { what, value: v.iter().copied().take(6).collect() })
    }
}
