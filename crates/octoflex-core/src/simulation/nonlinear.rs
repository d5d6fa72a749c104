//! Large deformations in the simulation: the global side of the corotational and
//! Neo-Hookean laws (element math in [`crate::fem::corotational`] and
//! [`crate::fem::neo_hookean`]).
//!
//! A *linearisation* at a displacement `u` holds what every solve needs:
//!
//! * the internal force `f_int(u) = Σ_c f_c(u_c)` and elastic energy `E(u)`;
//! * the tangent `K_T(u)`: corotational `Σ_c R_c (fill_c h K1) R_cᵀ` kept as the per-cell
//!   rotations and applied matrix-free ([`MatrixFreeOperator::apply_rotated`], the cost
//!   of the linear kernel plus two 3×3 products per cell node), Neo-Hookean the assembled
//!   projected element tangents in the pattern of `K`; assembled for the corotational law
//!   too when a preconditioner needs the matrix (Jacobi, a rebuilt multilevel hierarchy);
//! * the number of inverted cells (`det F ≤ 0` at the centre / at a Gauss point).
//!
//! Every operator of [`Simulation`] (`apply_system`, `system_matrix`, the preconditioners)
//! then uses `K_T` in place of `K`:
//!
//! * **implicit Euler** (one linearisation per step, at the start-of-step `u`):
//!   `(M(1+hβ) + (hα+h²) K_T + h² K_s) Δv = h (f − f_int(u) − K_s u − (α K_T + β M) v)`;
//! * **static equilibrium**: Newton, `K_T(x_k) Δx = f − f_int(x_k) − K_s x_k`, with a
//!   backtracking line search (Armijo on the total potential energy for Neo-Hookean, on
//!   the residual norm for corotational, whose tangent holds `R` fixed and is therefore
//!   not the exact derivative: its iterations converge linearly, Neo-Hookean's
//!   quadratically near the solution).
//!
//! Multilevel preconditioners with a tangent that changes every linearisation
//! ([`TangentPreconditioner`]): the default `Corotated` keeps the hierarchy of the *linear*
//! system (built once, keyed as for the linear law) and follows the rotations (corotated
//! coarse operators, or a conjugation by per-node rotations); `Rebuild` assembles `K_T`
//! and rebuilds the Galerkin hierarchy from it each time.

use super::*;
use crate::assembly::scatter as scatter_element;
use crate::fem::corotational;
use crate::fem::hex8::{unit_stiffness, ElementMatrix};
use crate::fem::neo_hookean::{self, NeoHookean};
pub use crate::fem::Law;
use rayon::prelude::*;
use std::borrow::Cow;

/// How a multilevel preconditioner (BPX, multigrid) follows a tangent that changes every
/// linearisation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TangentPreconditioner {
    /// The default: the preconditioner follows the rotations without a rebuild.
    ///
    /// * Multigrid, corotational law, time steps: the linear hierarchy's coarse operators
    ///   re-rotated at every linearisation, cell by cell (`A_l = B_l + c_k Σ_C R_C K_C R_Cᵀ`,
    ///   `K_C` the condensed linear stiffness of coarse cell `C`, `R_C` the polar factor of
    ///   the fill-weighted sum of the fine rotations under it; see
    ///   [`crate::solver::multigrid::CorotatedLevels`]), the finest level smoothing the
    ///   current tangent with its rotated block diagonal, plus one local smoothing step on
    ///   the nodes of cells strained beyond [`MultigridParams::local_smoothing_strain`]
    ///   (strongly strained cells near a load rotate unlike their neighbours, which only the
    ///   fine smoother sees; with an infinite threshold, one Chebyshev degree more on the
    ///   whole finest level instead). The first coarse level's correction is two V-cycles by
    ///   default (`MultigridParams::first_coarse_cycles`). The coarse space stays the
    ///   trilinear one (it holds the translations exactly), only its operators follow the
    ///   rotations, and no state is kept beyond the current rotations (a restored run
    ///   continues bit for bit).
    /// * BPX with the corotational law, and the Newton iterations of a corotational static
    ///   solve: the linear hierarchy conjugated by per-node rotations `R̄` (the polar factor
    ///   of the sum of the adjacent cells' rotations; identity on nodes with a fixed axis),
    ///   `z = R̄ P_lin(R̄ᵀ r)`: where a region has rotated rigidly by `Q`, its tangent is
    ///   `Q K Qᵀ` and `Q P_lin Qᵀ` preconditions it as `P_lin` does `K`. Symmetric positive
    ///   definite whatever the tangent (Newton's exact tangent may be indefinite cell by cell).
    /// * Neo-Hookean: the linear hierarchy; a time step's V-cycle applies the current
    ///   tangent on its finest level, a Newton iteration the linear one.
    Corotated,
    /// The reference: the Galerkin hierarchy rebuilt from the assembled current tangent at
    /// every linearisation (the exact coarse operators, at the cost of an assembly, the
    /// Galerkin products and a coarse factorisation per linearisation).
    Rebuild,
}

impl TangentPreconditioner {
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "corotated" => Some(Self::Corotated),
            "rebuild" => Some(Self::Rebuild),
            _ => None,
        }
    }
    pub fn name(&self) -> &'static str {
        match self {
            Self::Corotated => "corotated",
            Self::Rebuild => "rebuild",
        }
    }
    pub const NAMES: &'static [&'static str] = &["corotated", "rebuild"];
}

/// Newton settings of the nonlinear static solve.
#[derive(Debug, Clone, Copy)]
pub struct NewtonParams {
    /// Relative residual target `‖Π r‖ ≤ tol · max(‖Π f‖, ‖Π r₀‖)`. Default 1e-6.
    pub tolerance: f64,
    /// Newton iterations at most. Default 100.
    pub max_iterations: usize,
    /// Backtracking line search. Default true.
    pub line_search: bool,
}

impl Default for NewtonParams {
    fn default() -> Self {
        Self { tolerance: 1e-6, max_iterations: 100, line_search: true }
    }
}

/// The state of one linearisation (see the module docs).
pub(super) struct Linearization {
    /// Per-cell rotations (corotational only; empty otherwise).
    pub rotations: Vec<[f64; 9]>,
    /// Assembled tangent in the pattern of `K` (when needed).
    pub tangent: Option<Vec<[f64; 9]>>,
    /// Internal elastic force `f_int(u)`.
    pub force: Vec<f64>,
    /// Elastic energy (NaN where not evaluated: see `Simulation::linearize_for_step`).
    pub energy: f64,
    pub inverted: usize,
    /// Bumped at every linearisation (keys rebuilt preconditioners).
    pub version: u64,
    /// Corotational with the consistent tangent: `tangent` (assembled) is the operator,
    /// not the rotations.
    pub matrix_tangent: bool,
    /// Per-node rotations (corotational, where the linear hierarchy is conjugated by them:
    /// BPX and Newton iterations, see [`TangentPreconditioner::Corotated`]; else empty).
    pub node_rotations: Vec<[f64; 9]>,
    /// Per-cell strain `‖Rᵀ F − I‖_F` at the cell centre (corotational, where the cell
    /// rotations were computed in lanes; else empty): selects the finest level's locally
    /// smoothed nodes (see [`MultigridParams::local_smoothing_strain`]).
    pub strain: Vec<f64>,
}

/// Gathers the 24 nodal values of a cell.
#[inline]
fn cell_values(nodes: &[u32; 8], u: &[f64]) -> [f64; 24] {
    let mut out = [0.0; 24];
    for a in 0..8 {
        let n = 3 * nodes[a] as usize;
        out[3 * a..3 * a + 3].copy_from_slice(&u[n..n + 3]);
    }
    out
}

/// Per-cell result of an evaluation.
struct CellEval {
    rotation: [f64; 9],
    force: [f64; 24],
    energy: f64,
    inverted: bool,
    tangent: Option<Box<ElementMatrix>>,
}


/// Relative residual below which Newton uses the exact Neo-Hookean Hessian.
const EXACT_TANGENT_BELOW: f64 = 1e-2;

/// Cells whose rotations are computed together (see `corotational::cell_rotations`):
/// on the realtime liver at Nmax 5, one thread, 103-110 ns per cell in lanes of 8 against
/// 136-140 in lanes of 4 and 134-142 in lanes of 16 (a group iterates until its slowest
/// lane has converged).
const ROTATION_LANES: usize = 8;

/// Cells evaluated in parallel per chunk, then scattered serially (bounded memory).
const CHUNK: usize = 2048;

/// Up to this many cells, forces without an assembled tangent are evaluated for all cells
/// at once (~280 bytes per cell) and gathered per node in parallel; same bits as the
/// chunked serial scatter.
const PARALLEL_SCATTER_CELLS: usize = 1 << 18;

/// Evaluates the law at `u`: force, energy, inverted cells, rotations and (when
/// `assemble`) the assembled tangent. `u` must be finite.
pub(super) fn evaluate(body: &Body, material: &Material, ops: &Operators, law: Law, u: &[f64], assemble: bool) -> Linearization {
    evaluate_with(body, material, ops, law, u, assemble, true)
}

/// As [`evaluate`]. `project = true`: the default tangents (projected Neo-Hookean,
/// `R K Rᵀ` corotational); `false`: the exact ones (Neo-Hookean Hessian, symmetrised
/// consistent corotational tangent, assembled when `assemble`), possibly indefinite.
pub(super) fn evaluate_with(body: &Body, material: &Material, ops: &Operators, law: Law, u: &[f64], assemble: bool, project: bool) -> Linearization {
    let l = body.max_level();
    let h = body.cell_size(l);
    let fill = &body.octree.levels[l as usize].fill;
    let cells = body.cell_nodes();
    let (lambda, mu) = material.lame();
    let k1 = unit_stiffness(lambda, mu);
    let nh = NeoHookean::from_lame(lambda, mu);
    let grads = neo_hookean::gauss_gradients(h);
    let mut force = vec![0.0; u.len()];
    let mut rotations = if law == Law::Corotational { vec![[0.0; 9]; cells.len()] } else { Vec::new() };
    let mut tangent = if assemble { Some(vec![[0.0; 9]; ops.mass.len()]) } else { None };
    let mut energy = 0.0;
    let mut inverted = 0;
    if !assemble && law != Law::NeoHookean && cells.len() <= PARALLEL_SCATTER_CELLS && ops.node_cells_ptr.len() == u.len() / 3 + 1 {
        // All cells at once, then the force gathered per node in parallel over the node →
        // cell incidence (cells in increasing order: the bits of the serial scatter below).
        let w_of = |c: usize| fill[c] * h;
        // Rotations ROTATION_LANES cells at a time (the bits of one at a time, faster),
        // every cell's results written in place (no per-thread lists to concatenate).
        let n_cells = cells.len();
        let k1 = &k1;
        let mut cell_rot = vec![[0.0; 9]; n_cells];
        let mut cell_strain = vec![0.0; n_cells];
        let mut cell_force = vec![[0.0; 24]; n_cells];
        let mut cell_energy = vec![0.0; n_cells];
        let mut cell_inverted = vec![false; n_cells];
        cell_rot
            .par_chunks_mut(ROTATION_LANES)
            .zip(cell_strain.par_chunks_mut(ROTATION_LANES))
            .zip(cell_force.par_chunks_mut(ROTATION_LANES))
            .zip(cell_energy.par_chunks_mut(ROTATION_LANES))
            .zip(cell_inverted.par_chunks_mut(ROTATION_LANES))
            .enumerate()
            .with_min_len(16)
            .for_each(|(g, ((((rot, st), frc), en), inv))| {
                let (lo, m) = (g * ROTATION_LANES, rot.len());
                let uc: [[f64; 24]; ROTATION_LANES] = std::array::from_fn(|l| cell_values(&cells[lo + l.min(m - 1)], u));
                let frames = corotational::cell_rotations(&uc, h);
                for l in 0..m {
                    let (r, f, e) = corotational::element_with_rotation(k1, &uc[l], h, w_of(lo + l), &frames[l].rotation);
                    rot[l] = r;
                    st[l] = frames[l].strain;
                    frc[l] = f;
                    en[l] = e;
                    inv[l] = frames[l].inverted;
                }
            });
        let (nc, ptr) = (&ops.node_cells, &ops.node_cells_ptr);
        force.par_chunks_mut(3).enumerate().with_min_len(256).for_each(|(n, f)| {
            for &e in &nc[ptr[n] as usize..ptr[n + 1] as usize] {
                let (c, a) = ((e / 8) as usize, (e % 8) as usize);
                for (fd, &g) in f.iter_mut().zip(&cell_force[c][3 * a..3 * a + 3]) {
                    *fd += g;
                }
            }
        });
        for c in 0..n_cells {
            energy += cell_energy[c];
            inverted += cell_inverted[c] as usize;
        }
        let strain = if law == Law::Corotational { cell_strain } else { Vec::new() };
        if law == Law::Corotational {
            rotations = cell_rot;
        }
        return Linearization { rotations, tangent, force, energy, inverted, version: 0, matrix_tangent: false, node_rotations: Vec::new(), strain };
    }
    let mut start = 0;
    while start < cells.len() {
        let end = (start + CHUNK).min(cells.len());
        let evals: Vec<CellEval> = (start..end)
            .into_par_iter()
            .map(|c| {
                let uc = cell_values(&cells[c], u);
                match law {
                    Law::Corotational | Law::Linear => {
                        let w = fill[c] * h;
                        let (rotation, inverted) = corotational::cell_rotation(&uc, h);
                        let (rotation, force, energy) = corotational::element_with_rotation(&k1, &uc, h, w, &rotation);
                        let tangent = (assemble && !project).then(|| Box::new(corotational::consistent_tangent(&k1, &uc, h, w, false)));
                        CellEval { rotation, force, energy, inverted, tangent }
                    }
                    Law::NeoHookean => {
                        let s = neo_hookean::element(&nh, &grads, &uc, h, fill[c], assemble, project);
                        CellEval { rotation: [0.0; 9], force: s.force, energy: s.energy, inverted: s.min_j <= 0.0, tangent: s.tangent }
                    }
                }
            })
            .collect();
        for (k, e) in evals.iter().enumerate() {
            let c = start + k;
            let nodes = &cells[c];
            for a in 0..8 {
                let n = 3 * nodes[a] as usize;
                for d in 0..3 {
                    force[n + d] += e.force[3 * a + d];
                }
            }
            energy += e.energy;
            inverted += e.inverted as usize;
            if law == Law::Corotational {
                rotations[c] = e.rotation;
            }
            if let Some(t) = tangent.as_mut() {
                let blocks = &ops.cell_blocks[c];
                match &e.tangent {
                    Some(kt) => scatter_element(t, blocks, kt, 1.0),
                    None => {
                        let w = fill[c] * h;
                        for a in 0..8 {
                            for b in 0..8 {
                                let blk = corotational::rotated_block(&k1, &e.rotation, a, b, w);
                                let dst = &mut t[blocks[8 * a + b] as usize];
                                for q in 0..9 {
                                    dst[q] += blk[q];
                                }
                            }
                        }
                    }
                }
            }
        }
        start = end;
    }
    Linearization { rotations, tangent, force, energy, inverted, version: 0, matrix_tangent: law == Law::Corotational && !project && assemble, node_rotations: Vec::new(), strain: Vec::new() }
}

/// The corotational cell rotations at `u`, their strains and the number of inverted cells:
/// the ones of [`evaluate`] (the same bits), without the forces.
#[cfg(test)]
pub(super) fn cell_rotations_at(body: &Body, u: &[f64]) -> (Vec<[f64; 9]>, Vec<f64>, usize) {
    let (mut rotations, mut strain) = (Vec::new(), Vec::new());
    let inverted = cell_rotations_into(body, u, &mut rotations, &mut strain);
    (rotations, strain, inverted)
}

/// [`cell_rotations_at`] into `rotations` and `strain` (resized; their storage reused:
/// on the realtime liver at Nmax 6 fresh arrays cost their first-touch page faults, some
/// 3 MB per step). Returns the number of inverted cells.
pub(super) fn cell_rotations_into(body: &Body, u: &[f64], rotations: &mut Vec<[f64; 9]>, strain: &mut Vec<f64>) -> usize {
    let h = body.cell_size(body.max_level());
    let cells = body.cell_nodes();
    rotations.resize(cells.len(), [0.0; 9]);
    strain.resize(cells.len(), 0.0);
    rotations
        .par_chunks_mut(ROTATION_LANES)
        .zip(strain.par_chunks_mut(ROTATION_LANES))
        .enumerate()
        .with_min_len(16)
        .map(|(g, (rot, st))| {
            let (lo, m) = (g * ROTATION_LANES, rot.len());
            let uc: [[f64; 24]; ROTATION_LANES] = std::array::from_fn(|l| cell_values(&cells[lo + l.min(m - 1)], u));
            let frames = corotational::cell_rotations(&uc, h);
            let mut inverted = 0;
            for l in 0..m {
                (rot[l], st[l]) = (frames[l].rotation, frames[l].strain);
                inverted += frames[l].inverted as usize;
            }
            inverted
        })
        .sum()
}

/// `z = R̄ P(R̄ᵀ r)` with per-node rotations `R̄` (see [`TangentPreconditioner::Corotated`]).
pub(super) struct RotatedPreconditioner<'a, P: Preconditioner> {
    pub inner: P,
    pub rotations: &'a [[f64; 9]],
    pub tmp: Vec<f64>,
    pub tmp2: Vec<f64>,
}

impl<P: Preconditioner> Preconditioner for RotatedPreconditioner<'_, P> {
    fn apply(&mut self, r: &[f64], z: &mut [f64]) {
        let rot = self.rotations;
        self.tmp.par_chunks_mut(3).zip(r.par_chunks(3)).enumerate().with_min_len(1024).for_each(|(i, (t, x))| {
            t.copy_from_slice(&corotational::rot_t(&rot[i], [x[0], x[1], x[2]]));
        });
        self.inner.apply(&self.tmp, &mut self.tmp2);
        z.par_chunks_mut(3).zip(self.tmp2.par_chunks(3)).enumerate().with_min_len(1024).for_each(|(i, (o, x))| {
            o.copy_from_slice(&corotational::rot(&rot[i], [x[0], x[1], x[2]]));
        });
    }
}

/// `(β, s_a)` of every corner block `K1_aa = α I + β s_a s_aᵀ` of the unit stiffness,
/// from its entries `k1(row, col)`.
fn corner_diagonal_forms(k1: impl Fn(usize, usize) -> f64) -> [(f64, [f64; 3]); 8] {
    std::array::from_fn(|a| {
        let s = [0, 1, 2].map(|d| if (a >> d) & 1 == 1 { 1.0 } else { -1.0 });
        // Off-diagonal (x, y) entry is β s_x s_y.
        let beta = k1(3 * a, 3 * a + 1) * s[0] * s[1];
        (beta, s)
    })
}

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

impl Simulation {
    /// The constitutive law of the elastic forces.
    pub fn law(&self) -> Law {
        self.law
    }

    /// Selects the law. The state is kept; the next step or solve linearises at it.
    pub fn set_law(&mut self, law: Law) {
        self.law = law;
        self.lin = None;
        self.system_version += 1;
        self.multilevel = None;
    }

    /// How multilevel preconditioners follow the changing tangent of a nonlinear law.
    pub fn tangent_preconditioner(&self) -> TangentPreconditioner {
        self.tangent_preconditioner
    }

    pub fn set_tangent_preconditioner(&mut self, mode: TangentPreconditioner) {
        self.tangent_preconditioner = mode;
        self.multilevel = None;
    }

    /// Newton settings of the nonlinear static solve.
    pub fn newton_params(&self) -> NewtonParams {
        self.newton
    }

    pub fn set_newton_params(&mut self, p: NewtonParams) -> Result<(), SimulationError> {
        if !(p.tolerance.is_finite() && p.tolerance > 0.0) || p.max_iterations == 0 {
            return Err(SimulationError::NewtonParams { tolerance: p.tolerance, max_iterations: p.max_iterations });
        }
        self.newton = p;
        Ok(())
    }

    pub(super) fn nonlinear(&self) -> bool {
        self.law != Law::Linear
    }

    /// Whether the current basis needs the assembled tangent.
    fn needs_assembled_tangent(&self) -> bool {
        self.law == Law::NeoHookean
            || match self.solver.basis {
                Basis::Jacobi => true,
                Basis::Bpx | Basis::Multigrid => self.tangent_preconditioner == TangentPreconditioner::Rebuild,
                _ => false,
            }
    }

    /// Linearises the law at `u` (stored; every operator then uses its tangent).
    pub(super) fn linearize(&mut self, u: &[f64]) {
        self.linearize_with(u, true)
    }

    /// The linearisation of a time step: [`linearize`](Self::linearize), except for the
    /// corotational law with the matrix-free tangent, whose force comes from the rotated
    /// matrix-free kernel ([`MatrixFreeOperator::corotational_force`]: no per-cell force
    /// array to gather, the cells in the kernel's cache-friendly order) and whose energy is
    /// not evaluated (NaN; a step does not need it).
    pub(super) fn linearize_for_step(&mut self, u: &[f64]) {
        if self.law != Law::Corotational || self.needs_assembled_tangent() {
            return self.linearize(u);
        }
        // (The previous linearisation's arrays are reused: every entry is overwritten.)
        let (mut rotations, mut strain, mut force) = match self.lin.take() {
            Some(old) => (old.rotations, old.strain, old.force),
            None => Default::default(),
        };
        let inverted = cell_rotations_into(&self.body, u, &mut rotations, &mut strain);
        force.resize(u.len(), 0.0);
        self.matrix_free.corotational_force(&rotations, u, &mut force);
        let mut lin = Linearization { rotations, tangent: None, force, energy: f64::NAN, inverted, version: 0, matrix_tangent: false, node_rotations: Vec::new(), strain };
        if self.rotates_nodes() {
            lin.node_rotations = self.node_rotations(&lin.rotations);
        }
        self.lin_version += 1;
        lin.version = self.lin_version;
        self.lin = Some(lin);
    }

    /// As [`linearize`](Self::linearize); `project = false` keeps the exact Neo-Hookean
    /// Hessian (possibly indefinite).
    fn linearize_with(&mut self, u: &[f64], project: bool) {
        let assemble = self.needs_assembled_tangent() || !project;
        let mut lin = evaluate_with(&self.body, &self.material, &self.ops, self.law, u, assemble, project);
        if self.law == Law::Corotational && self.rotates_nodes() {
            lin.node_rotations = self.node_rotations(&lin.rotations);
        }
        self.lin_version += 1;
        lin.version = self.lin_version;
        self.lin = Some(lin);
    }

    /// Per-node rotations: polar factor of the sum of the adjacent cells' rotations;
    /// identity where any axis of the node is fixed.
    fn node_rotations(&self, cell_rot: &[[f64; 9]]) -> Vec<[f64; 9]> {
        let n = self.body.node_count();
        let fixed = &self.constraints.fixed;
        let (nc, ptr) = (&self.ops.node_cells, &self.ops.node_cells_ptr);
        // Per node, the sum over the incident cells in increasing cell order (the bits of a
        // serial scatter over the cells), in parallel over the nodes.
        (0..n)
            .into_par_iter()
            .with_min_len(256)
            .map(|i| {
                if fixed[3 * i] || fixed[3 * i + 1] || fixed[3 * i + 2] {
                    return [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
                }
                let mut m = [0.0; 9];
                for &e in &nc[ptr[i] as usize..ptr[i + 1] as usize] {
                    let r = &cell_rot[(e / 8) as usize];
                    for q in 0..9 {
                        m[q] += r[q];
                    }
                }
                let f = nalgebra::Matrix3::from_row_slice(&m);
                corotational::to_rows(&corotational::polar_rotation(&f))
            })
            .collect()
    }

    /// Whether the tangent preconditioner conjugates the linear hierarchy by per-node
    /// rotations (the default with BPX, and in Newton iterations).
    fn rotates_nodes(&self) -> bool {
        self.tangent_preconditioner == TangentPreconditioner::Corotated && (self.solver.basis == Basis::Bpx || self.in_newton)
    }

    /// Whether the multigrid re-rotates its coarse levels at every linearisation (the
    /// default for corotational time steps).
    pub(super) fn corotates_levels(&self) -> bool {
        self.law == Law::Corotational && self.solver.basis == Basis::Multigrid && self.tangent_preconditioner == TangentPreconditioner::Corotated && !self.in_newton
    }

    /// Whether the V-cycle's finest level applies the linear operator the hierarchy was
    /// built from instead of the current tangent: in Newton iterations, whose exact tangent
    /// may be indefinite cell by cell (a smoother on it would not be SPD).
    pub(super) fn linear_fine_level(&self) -> bool {
        self.nonlinear() && self.tangent_preconditioner == TangentPreconditioner::Corotated && self.in_newton
    }

    /// [`rotated_diagonal_change_at`](Self::rotated_diagonal_change_at) of every node.
    #[cfg(test)]
    pub(super) fn rotated_diagonal_change(&self, rotations: &[[f64; 9]]) -> Vec<[f64; 9]> {
        let change = self.rotated_diagonal_change_at(rotations);
        (0..self.body.node_count()).into_par_iter().with_min_len(256).map(change).collect()
    }

    /// The corotated levels' inputs of the current linearisation, as a function of the node
    /// `i` (evaluated by the pass that uses it):
    /// `Σ_c w_c (R_c K1_aa R_cᵀ − K1_aa)` over its cells `c` (corner `a`), `w_c = fill_c h`.
    ///
    /// A corner block of the unit cube's stiffness is `K1_aa = α I + β s_a s_aᵀ` (`s_a` the
    /// corner's sign vector, by the cube's reflection symmetries), so its rotated change is
    /// `β ((R s_a)(R s_a)ᵀ − s_a s_aᵀ)`: nine multiply-adds per cell corner.
    pub(super) fn rotated_diagonal_change_at<'a>(&'a self, rotations: &'a [[f64; 9]]) -> impl Fn(usize) -> [f64; 9] + Sync + 'a {
        let l = self.body.max_level();
        let h = self.body.cell_size(l);
        let fill = &self.body.octree.levels[l as usize].fill;
        // (The operator's `K1`, not integrated again: 6 µs per refresh.)
        let corner = corner_diagonal_forms(|i, j| self.matrix_free.unit_stiffness_entry(i, j));
        let (nc, ptr) = (&self.ops.node_cells, &self.ops.node_cells_ptr);
        move |i| {
            let mut d = [0.0; 9];
            for &e in &nc[ptr[i] as usize..ptr[i + 1] as usize] {
                let (c, a) = ((e / 8) as usize, (e % 8) as usize);
                let (beta, s) = corner[a];
                let r = &rotations[c];
                let v = corotational::rot(r, s);
                let w = beta * fill[c] * h;
                for p in 0..3 {
                    for q in 0..3 {
                        d[3 * p + q] += w * (v[p] * v[q] - s[p] * s[q]);
                    }
                }
            }
            d
        }
    }

    /// Per-node rotations of the conjugated linear hierarchy, when in use.
    pub(super) fn rotated_nodes(&self) -> Option<&[[f64; 9]]> {
        match self.current_lin() {
            Some(l) if self.rotates_nodes() && !l.node_rotations.is_empty() => Some(&l.node_rotations),
            _ => None,
        }
    }

    /// The current linearisation when the law is nonlinear and one exists.
    pub(super) fn current_lin(&self) -> Option<&Linearization> {
        if self.nonlinear() { self.lin.as_ref() } else { None }
    }

    /// Values of the current stiffness (tangent) in the pattern of `K`: the linear `K`,
    /// the assembled tangent, or the rotated matrix assembled on demand.
    pub(super) fn stiffness_values(&self) -> Cow<'_, Vec<[f64; 9]>> {
        match self.current_lin() {
            None => Cow::Borrowed(&self.ops.stiffness.vals),
            Some(lin) => match &lin.tangent {
                Some(t) => Cow::Borrowed(t),
                None => Cow::Owned(self.assemble_rotated(&lin.rotations)),
            },
        }
    }

    fn assemble_rotated(&self, rotations: &[[f64; 9]]) -> Vec<[f64; 9]> {
        let l = self.body.max_level();
        let h = self.body.cell_size(l);
        let fill = &self.body.octree.levels[l as usize].fill;
        let (lambda, mu) = self.material.lame();
        let k1 = unit_stiffness(lambda, mu);
        let mut t = vec![[0.0; 9]; self.ops.mass.len()];
        for (c, blocks) in self.ops.cell_blocks.iter().enumerate() {
            for a in 0..8 {
                for b in 0..8 {
                    let blk = corotational::rotated_block(&k1, &rotations[c], a, b, fill[c] * h);
                    let dst = &mut t[blocks[8 * a + b] as usize];
                    for q in 0..9 {
                        dst[q] += blk[q];
                    }
                }
            }
        }
        t
    }

    /// `y = c_m M x + c_k K_T x` with the current tangent (no springs).
    pub(super) fn apply_tangent_combined(&self, lin: &Linearization, cm: f64, ck: f64, x: &[f64], y: &mut [f64]) {
        match (&lin.tangent, self.law) {
            (_, Law::Corotational) if !lin.matrix_tangent => self.matrix_free.apply_rotated(ck, cm, &lin.rotations, x, y),
            (Some(t), _) => {
                if cm != 0.0 {
                    self.ops.stiffness.apply_combined(&[(ck, t), (cm, &self.ops.mass)], x, y)
                } else {
                    self.ops.stiffness.apply_combined(&[(ck, t)], x, y)
                }
            }
            (None, _) => self.matrix_free.apply_combined(ck, cm, x, y),
        }
    }

    /// Elastic force of the current law at `u` plus the spring stiffness part `K_s u`.
    pub(super) fn internal_force(&self, u: &[f64]) -> Vec<f64> {
        let mut y = vec![0.0; u.len()];
        if self.nonlinear() {
            y = evaluate(&self.body, &self.material, &self.ops, self.law, u, false).force;
        } else {
            self.matrix_free.apply_combined(1.0, 0.0, u, &mut y);
        }
        for s in self.springs.iter().flatten() {
            s.apply_add(1.0, u, &mut y);
        }
        y
    }

    /// Elastic energy of the current law at the current displacement.
    pub fn elastic_energy(&self) -> f64 {
        if self.nonlinear() {
            evaluate(&self.body, &self.material, &self.ops, self.law, &self.u, false).energy
        } else {
            let mut y = vec![0.0; self.u.len()];
            self.matrix_free.apply_combined(1.0, 0.0, &self.u, &mut y);
            0.5 * crate::solver::cg::dot(&self.u, &y)
        }
    }

    /// Elastic force of the current law at the current displacement (no springs).
    pub fn elastic_force(&self) -> Vec<f64> {
        self.elastic_force_at(&self.u)
    }

    /// Elastic force of the current law at a displacement `u` (`3 n` values).
    pub fn elastic_force_at(&self, u: &[f64]) -> Vec<f64> {
        if self.nonlinear() {
            evaluate(&self.body, &self.material, &self.ops, self.law, u, false).force
        } else {
            let mut y = vec![0.0; u.len()];
            self.matrix_free.apply_combined(1.0, 0.0, u, &mut y);
            y
        }
    }

    /// Number of inverted cells at the current displacement (`det F ≤ 0` at the cell
    /// centre for linear/corotational, at any Gauss point for Neo-Hookean).
    pub fn inverted_cells(&self) -> usize {
        let law = if self.law == Law::NeoHookean { Law::NeoHookean } else { Law::Corotational };
        evaluate(&self.body, &self.material, &self.ops, law, &self.u, false).inverted
    }

    /// Total potential `E(x) + ½ xᵀ K_s x − fᵀ x` (the Newton merit of Neo-Hookean).
    fn potential(&self, energy: f64, x: &[f64], f: &[f64]) -> f64 {
        let mut ks = vec![0.0; x.len()];
        for s in self.springs.iter().flatten() {
            s.apply_add(1.0, x, &mut ks);
        }
        energy + 0.5 * crate::solver::cg::dot(x, &ks) - crate::solver::cg::dot(f, x)
    }

    /// Residual `Π (f − f_int(x) − K_s x)` from a force.
    fn residual_from(&self, f: &[f64], force: &[f64], x: &[f64]) -> Vec<f64> {
        let mut r: Vec<f64> = (0..x.len()).map(|i| f[i] - force[i]).collect();
        for s in self.springs.iter().flatten() {
            s.apply_add(-1.0, x, &mut r);
        }
        for (ri, &fx) in r.iter_mut().zip(&self.constraints.fixed) {
            if fx {
                *ri = 0.0;
            }
        }
        r
    }

    /// Solves `K_T dx = r` (`dx = 0` on fixed DOFs) with the current linearisation.
    fn newton_direction(&mut self, r: &[f64], relative: f64, direct: bool, cg_total: &mut CgInfo, setup: &mut f64) -> Result<Vec<f64>, SimulationError> {
        let mut dx = vec![0.0; r.len()];
        if direct {
            let trip = self.system_triplets(0.0, 1.0, 1.0);
            let solver = DirectSolver::new(r.len(), &trip, &self.constraints.fixed)?;
            let mut apply = |p: &[f64], q: &mut [f64]| self.apply_system(0.0, 1.0, 1.0, p, q);
            solver.solve(&mut apply, r, &mut dx, &self.constraints.fixed);
        } else {
            // Neo-Hookean: inexact Newton, CG to the forcing tolerance
            // η_k = min(0.1, ‖r_k‖/‖r_0‖) (never below the solver tolerance); η_k → 0 like
            // ‖r_k‖ keeps the quadratic convergence. Corotational (a linearly convergent
            // fixed-tangent iteration) solves to the solver tolerance.
            let saved = self.solver.tolerance;
            if self.law == Law::NeoHookean {
                self.solver.tolerance = saved.max(0.1f64.min(relative));
            }
            let (cg, s) = self.run_cg(0.0, 1.0, 1.0, r, &mut dx, None);
            self.solver.tolerance = saved;
            *setup += s;
            cg_total.iterations += cg.iterations;
            cg_total.relative_residual = cg.relative_residual;
            cg_total.converged = cg.converged;
        }
        Ok(dx)
    }

    /// Newton's method for the static equilibrium of a nonlinear law (see the module
    /// docs). `direct` solves each Newton system by sparse Cholesky instead of CG.
    pub(super) fn solve_static_newton(&mut self, monitor: Option<&mut dyn FnMut(usize, &[f64])>, direct: bool) -> Result<StaticInfo, SimulationError> {
        // The corotated levels would smooth with the exact (possibly indefinite) tangent:
        // Newton uses the linear hierarchy conjugated by the node rotations.
        self.in_newton = true;
        let r = self.solve_static_newton_inner(monitor, direct);
        self.in_newton = false;
        r
    }

    fn solve_static_newton_inner(&mut self, mut monitor: Option<&mut dyn FnMut(usize, &[f64])>, direct: bool) -> Result<StaticInfo, SimulationError> {
        let t0 = Instant::now();
        let f = self.external_force();
        let mut x = self.u.clone();
        self.apply_prescribed(&mut x);
        let free_norm = |v: &[f64], fixed: &[bool]| v.iter().zip(fixed).filter(|p| !*p.1).map(|p| p.0 * p.0).sum::<f64>().sqrt();
        let fnorm = free_norm(&f, &self.constraints.fixed);
        let params = self.newton;
        let mut history = Vec::new();
        let mut cg_total = CgInfo::default();
        let mut setup = 0.0;
        let mut converged = false;
        let mut reference = fnorm;
        let mut rn = 0.0;
        let mut newton_iterations = 0;
        // Neo-Hookean: projected tangent far from the solution, the exact Hessian once the
        // residual is small (quadratic convergence). Corotational: the symmetrised
        // consistent tangent from the start (`R K Rᵀ` alone converges linearly and stalls at
        // large rotations). Both fall back to the default tangent for good when the exact
        // step is not a descent direction. Not with a multilevel hierarchy rebuilt from the
        // tangent (its coarse Cholesky needs a definite matrix).
        let exact_allowed = !(matches!(self.solver.basis, Basis::Bpx | Basis::Multigrid)
            && self.tangent_preconditioner == TangentPreconditioner::Rebuild);
        let mut exact = false;
        let mut exact_failed = false;
        for it in 0..=params.max_iterations {
            self.linearize_with(&x, !exact);
            let lin = self.lin.as_ref().expect("just linearised");
            if !lin.energy.is_finite() || lin.force.iter().any(|v| !v.is_finite()) {
                return Err(SimulationError::Diverged { iterations: cg_total.iterations });
            }
            let r = self.residual_from(&f, &lin.force, &x);
            let energy = lin.energy;
            rn = norm(&r);
            // (A norm that overflows, e.g. of a 1e300 N load, cannot be made small.)
            if !(rn.is_finite() && fnorm.is_finite()) {
                return Err(SimulationError::Diverged { iterations: cg_total.iterations });
            }
            if it == 0 {
                reference = fnorm.max(rn).max(f64::MIN_POSITIVE);
            }
            history.push(rn / reference);
            if let Some(m) = monitor.as_mut() {
                m(it, &x);
            }
            if rn <= params.tolerance * reference {
                converged = true;
                break;
            }
            if it == params.max_iterations {
                break;
            }
            newton_iterations = it + 1;
            let switch_below = if self.law == Law::NeoHookean { EXACT_TANGENT_BELOW } else { f64::INFINITY };
            if exact_allowed && !exact && !exact_failed && rn <= switch_below * reference {
                exact = true;
                self.linearize_with(&x, false);
            }
            // Solve K_T dx = r, dx = 0 on fixed DOFs.
            let mut dx = self.newton_direction(&r, rn / reference, direct, &mut cg_total, &mut setup)?;
            if exact && !(crate::solver::cg::dot(&r, &dx) > 0.0) {
                // Not a descent direction: back to the projected tangent for good.
                exact = false;
                exact_failed = true;
                self.linearize_with(&x, true);
                dx = self.newton_direction(&r, rn / reference, direct, &mut cg_total, &mut setup)?;
            }
            if dx.iter().any(|v| !v.is_finite()) {
                return Err(SimulationError::Diverged { iterations: cg_total.iterations });
            }
            // Line search. Neo-Hookean: backtracking (Armijo) on the total potential
            // `E(x) + ½ xᵀK_s x − fᵀx`. Corotational: backtracking until ‖r‖ decreases.
            // (Measured on the 45° cantilever: full steps without a safeguard converge
            // faster at small loads but diverge near the full load; a merit on the
            // corotational potential, whose gradient f_int is only up to O(strain²), fails
            // too; the monotone residual is slow but the only robust choice found.)
            let mut alpha = 1.0;
            let slope = -crate::solver::cg::dot(&r, &dx);
            let merit0 = if self.law == Law::NeoHookean { self.potential(energy, &x, &f) } else { rn };
            let mut xt = x.clone();
            loop {
                for i in 0..x.len() {
                    xt[i] = x[i] + alpha * dx[i];
                }
                if !params.line_search || alpha <= 1.0 / 1024.0 {
                    break;
                }
                let e = evaluate(&self.body, &self.material, &self.ops, self.law, &xt, false);
                let ok = if self.law == Law::NeoHookean {
                    let m = self.potential(e.energy, &xt, &f);
                    m.is_finite() && m <= merit0 + 1e-4 * alpha * slope.min(0.0)
                } else {
                    let m = norm(&self.residual_from(&f, &e.force, &xt));
                    m.is_finite() && m <= (1.0 - 1e-4 * alpha) * merit0
                };
                if ok {
                    break;
                }
                alpha *= 0.5;
            }
            x = xt;
        }
        let inverted = self.lin.as_ref().map_or(0, |l| l.inverted);
        if x.iter().any(|v| !v.is_finite()) {
            return Err(SimulationError::Diverged { iterations: cg_total.iterations });
        }
        self.u = x;
        self.v.iter_mut().for_each(|v| *v = 0.0);
        if !converged {
            return Err(SimulationError::NewtonNoConvergence {
                law: self.law.name(),
                residual: rn / reference,
                iterations: newton_iterations,
                tolerance: params.tolerance,
                inverted,
            });
        }
        Ok(StaticInfo {
            converged: true,
            cg: cg_total,
            wall_time: t0.elapsed().as_secs_f64(),
            preconditioner_setup: setup,
            newton_iterations,
            newton_residuals: history,
            inverted_cells: inverted,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::octree::{BodyParams, FillSource, RootCube};
    use crate::solver::multigrid::LocalSmoothing;

    /// The parallel per-node gather of `evaluate` and of the node rotations gives the bits
    /// of the serial scatter over the cells in order (the former code, written out here).
    #[test]
    fn parallel_force_and_node_rotation_sums_match_the_serial_scatter_bitwise() {
        let p = BodyParams { max_level: 3, root: Some(RootCube { origin: [0.0; 3], size: 1.0 }), ..Default::default() };
        let body = Arc::new(Body::new(FillSource::Box { lo: [0.0; 3], hi: [0.93, 0.61, 0.47] }, &p).unwrap());
        let mut sim = Simulation::new(body.clone(), Material::default()).unwrap();
        sim.set_law(Law::Corotational);
        let n = sim.dofs();
        let u: Vec<f64> = (0..n).map(|i| 0.05 * ((i as f64) * 0.37).sin()).collect();
        let lin = evaluate(&sim.body, &sim.material, &sim.ops, Law::Corotational, &u, false);
        let l = body.max_level();
        let h = body.cell_size(l);
        let fill = &body.octree.levels[l as usize].fill;
        let (lambda, mu) = sim.material.lame();
        let k1 = unit_stiffness(lambda, mu);
        let mut force = vec![0.0; n];
        let mut energy = 0.0;
        let mut sum = vec![[0.0; 9]; body.node_count()];
        for (c, nodes) in body.cell_nodes().iter().enumerate() {
            let uc = cell_values(nodes, &u);
            let (r, _) = corotational::cell_rotation(&uc, h);
            let (r, f, e) = corotational::element_with_rotation(&k1, &uc, h, fill[c] * h, &r);
            assert_eq!(r, lin.rotations[c]);
            for a in 0..8 {
                for d in 0..3 {
                    force[3 * nodes[a] as usize + d] += f[3 * a + d];
                }
                for q in 0..9 {
                    sum[nodes[a] as usize][q] += r[q];
                }
            }
            energy += e;
        }
        assert!(force.iter().zip(&lin.force).all(|(a, b)| a.to_bits() == b.to_bits()), "force bits differ");
        assert_eq!(energy.to_bits(), lin.energy.to_bits());
        let nodes = sim.node_rotations(&lin.rotations);
        for (i, m) in sum.iter().enumerate() {
            let want = corotational::to_rows(&corotational::polar_rotation(&nalgebra::Matrix3::from_row_slice(m)));
            assert_eq!(nodes[i], want, "node {i}");
        }
    }

    /// The step's corotational force through the rotated matrix-free kernel equals the
    /// element path of `evaluate` (rotations and inverted count bit for bit, forces to
    /// round-off), with every kernel this CPU runs, on a twisted, partially filled body
    /// that is also rotated rigidly by 150° and moved by a metre.
    #[test]
    fn kernel_corotational_force_equals_the_element_force() {
        use crate::assembly::{MatrixFreeKernel, MatrixFreeOperator, MatrixFreeParams};
        let p = BodyParams { max_level: 4, root: Some(RootCube { origin: [0.0; 3], size: 1.0 }), ..Default::default() };
        let body = Arc::new(Body::new(FillSource::Box { lo: [0.0, 0.03, 0.0], hi: [0.97, 0.6, 0.47] }, &p).unwrap());
        let mut sim = Simulation::new(body.clone(), Material::default()).unwrap();
        sim.set_law(Law::Corotational);
        let q = nalgebra::Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(nalgebra::Vector3::new(0.3, -0.5, 0.8)), 150f64.to_radians());
        for rigid in [false, true] {
            let u: Vec<f64> = (0..body.node_count())
                .flat_map(|i| {
                    let x: [f64; 3] = body.node_position(i);
                    // A twist about x plus a wobble, then (optionally) a rigid motion.
                    let t: f64 = 0.8 * x[0];
                    let (c, s) = (t.cos(), t.sin());
                    let y = [x[0] + 0.02 * (7.0 * x[2]).sin(), c * (x[1] - 0.3) - s * (x[2] - 0.2) + 0.3, s * (x[1] - 0.3) + c * (x[2] - 0.2) + 0.2];
                    let y = if rigid { (q * nalgebra::Vector3::from(y)).into() } else { y };
                    let off = if rigid { 1.0 } else { 0.0 };
                    [y[0] - x[0] + off, y[1] - x[1], y[2] - x[2] - off]
                })
                .collect();
            let want = evaluate(&sim.body, &sim.material, &sim.ops, Law::Corotational, &u, false);
            let (rot, _, inverted) = cell_rotations_at(&body, &u);
            assert_eq!(rot, want.rotations);
            assert_eq!(inverted, want.inverted);
            let scale = want.force.iter().fold(0.0f64, |m, x| m.max(x.abs()));
            assert!(scale > 0.0);
            for kernel in [MatrixFreeKernel::Portable, MatrixFreeKernel::Avx2, MatrixFreeKernel::Avx512].into_iter().filter(|k| k.is_supported()) {
                let mf = MatrixFreeOperator::with_params(&body, &sim.material, &MatrixFreeParams { kernel: Some(kernel), ..Default::default() });
                let mut f = vec![f64::NAN; u.len()];
                mf.corotational_force(&rot, &u, &mut f);
                let err = f.iter().zip(&want.force).fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
                assert!(err <= 1e-12 * scale, "{kernel:?}, rigid {rigid}: {err:e} against {scale:e}");
            }
            sim.linearize_for_step(&u);
            let lin = sim.lin.as_ref().unwrap();
            assert_eq!(lin.rotations, want.rotations);
            assert!(lin.force.iter().zip(&want.force).all(|(a, b)| (a - b).abs() <= 1e-12 * scale));
        }
    }

    /// A step reports where its time went: the phases lie within the step's wall time,
    /// and only the corotated multigrid refreshes a preconditioner at every step.
    #[test]
    fn step_phases_add_up_within_the_step() {
        for (law, basis) in [(Law::Linear, Basis::Multigrid), (Law::Corotational, Basis::Multigrid), (Law::Corotational, Basis::Jacobi)] {
            let (_, mut sim) = crate::test_scenes::constrained_half_filled_box();
            sim.set_gravity([0.0, 0.0, -9.81]).unwrap();
            sim.set_law(law);
            sim.set_solver(SolverParams { basis, tolerance: 0.0, max_iterations: 2, ..Default::default() }).unwrap();
            for k in 0..3 {
                let info = sim.step(0.01).unwrap();
                let p = info.phases;
                assert!([p.forces, p.preconditioner_refresh, p.start, p.cg].iter().all(|&t| t >= 0.0), "{p:?}");
                assert!(p.forces > 0.0 && p.cg > 0.0, "{p:?}");
                assert!(p.forces + p.preconditioner_refresh + p.start + p.cg <= info.wall_time, "{p:?} vs {}", info.wall_time);
                let refreshes = law == Law::Corotational && basis == Basis::Multigrid;
                assert_eq!(p.preconditioner_refresh > 0.0, refreshes, "{law:?} {basis:?}: {p:?}");
                // The start combines earlier solutions from the second step on.
                assert_eq!(p.start > 0.0, k > 0, "{law:?} {basis:?} step {k}: {p:?}");
            }
        }
    }

    /// The corotated V-cycle stays symmetric positive definite at a strongly and unevenly
    /// rotated state (a twisted, partially filled body, one-axis constraints included):
    /// `xᵀBy = yᵀBx`, `xᵀBx > 0`; with two levels and with four levels and the first coarse
    /// level's two-cycle correction; with the local smoothing step on some nodes, on every
    /// free node, and without it (the extra degree everywhere).
    #[test]
    fn corotated_vcycle_is_symmetric_positive_definite_when_rotated() {
        for coarse in [1000, 100] {
            for strain in [0.5, 0.0, f64::INFINITY, 1e9] {
                corotated_vcycle_is_spd(coarse, strain);
            }
        }
    }

    fn corotated_vcycle_is_spd(coarse_max_dofs: usize, local_smoothing_strain: f64) {
        let (body, mut sim) = crate::test_scenes::constrained_half_filled_box();
        sim.multigrid.coarse_max_dofs = coarse_max_dofs;
        sim.multigrid.first_coarse_cycles = 2;
        sim.multigrid.local_smoothing_strain = local_smoothing_strain;
        sim.set_law(Law::Corotational);
        assert_eq!(sim.tangent_preconditioner(), TangentPreconditioner::Corotated);
        sim.set_solver(SolverParams { basis: Basis::Multigrid, tolerance: 0.0, max_iterations: 1, ..Default::default() }).unwrap();
        // Twist about x by up to 150° along the body, plus noise.
        let n = body.node_count();
        let mut u = vec![0.0; 3 * n];
        for i in 0..n {
            let x = body.node_position(i);
            let t = 2.6 * x[0];
            let (y, z) = (x[1] - 0.3, x[2] - 0.25);
            u[3 * i + 1] = y * t.cos() - z * t.sin() - y + 0.01 * ((i as f64) * 0.7).sin();
            u[3 * i + 2] = y * t.sin() + z * t.cos() - z + 0.01 * ((i as f64) * 1.3).cos();
        }
        sim.linearize(&u);
        let (cm, ck, cs) = (1.0, 2e-4, 1e-4);
        sim.prepare_multilevel(cm, ck, cs);
        sim.corotate_levels();
        let mut cache = sim.multilevel.take().unwrap();
        let MultilevelPre::Mg(mg) = &mut cache.pre else { panic!("multigrid") };
        assert_eq!(mg.first_coarse_single_cycle(), coarse_max_dofs == 1000, "coarse {coarse_max_dofs}");
        let mask = sim.constraints.fixed.clone();
        let fine = |p: &[f64], q: &mut [f64]| sim.apply_system(cm, ck, cs, p, q);
        let free = (0..n).filter(|&i| (0..3).all(|d| !mask[3 * i + d])).count();
        let set = cache.local.as_ref();
        let selected = set.map(|s| s.nodes.len());
        // (The extra degree everywhere exactly where no node gets the local step.)
        match local_smoothing_strain {
            t if t == f64::INFINITY => assert!(selected.is_none()),
            1e9 => assert_eq!(selected, Some(0)),
            0.0 => assert_eq!(selected, Some(free)),
            _ => assert!(selected.is_some_and(|k| k > 0 && k < free), "{selected:?} of {free} nodes"),
        }
        let degree = sim.multigrid.smoother_degree;
        assert_eq!(mg.fine_smoother_degree(), if selected.unwrap_or(0) == 0 { degree + 1 } else { degree });
        let lin = sim.lin.as_ref().unwrap();
        let local_apply = |p: &[f64], q: &mut [f64]| sim.apply_system_local(set.unwrap(), lin, cm, ck, cs, p, q);
        let local = set.map(|s| LocalSmoothing { nodes: &s.nodes, apply: &local_apply });
        let mut pre = mg.with_fine_local(&body.hierarchy, &fine, local);
        for trial in 0..4 {
            let mut x: Vec<f64> = (0..3 * n).map(|i| ((i * 7 + trial * 13) as f64 * 0.618).sin()).collect();
            let mut y: Vec<f64> = (0..3 * n).map(|i| ((i * 3 + trial * 29) as f64 * 1.414).cos()).collect();
            for i in 0..3 * n {
                if mask[i] {
                    x[i] = 0.0;
                    y[i] = 0.0;
                }
            }
            crate::test_scenes::assert_symmetric_positive(&mut pre, &x, &y, 1e-9, &format!("corotated V-cycle, coarse {coarse_max_dofs}, local smoothing strain {local_smoothing_strain}"));
        }
    }

    /// The corner-block shortcut `β ((R s)(R s)ᵀ − s sᵀ)` of `rotated_diagonal_change`
    /// equals `R K1_aa Rᵀ − K1_aa` summed over the cells (the unit cube's corner blocks have
    /// the form `α I + β s sᵀ`).
    #[test]
    fn rotated_diagonal_change_equals_the_rotated_corner_blocks() {
        let p = BodyParams { max_level: 3, root: Some(RootCube { origin: [0.0; 3], size: 1.0 }), ..Default::default() };
        let body = Arc::new(Body::new(FillSource::Box { lo: [0.0; 3], hi: [0.93, 0.61, 0.47] }, &p).unwrap());
        let sim = Simulation::new(body.clone(), Material { poisson: 0.41, ..Default::default() }).unwrap();
        let cells = body.cell_nodes();
        let rot: Vec<[f64; 9]> = (0..cells.len())
            .map(|c| corotational::to_rows(&nalgebra::Rotation3::from_euler_angles(0.3 * c as f64, 1.0 - 0.2 * c as f64, 0.05 * c as f64).into_inner()))
            .collect();
        let got = sim.rotated_diagonal_change(&rot);
        let l = body.max_level();
        let h = body.cell_size(l);
        let fill = &body.octree.levels[l as usize].fill;
        let (lambda, mu) = sim.material.lame();
        let k1 = unit_stiffness(lambda, mu);
        let mut want = vec![[0.0; 9]; body.node_count()];
        for (c, nodes) in cells.iter().enumerate() {
            for a in 0..8 {
                let w = fill[c] * h;
                let rb = corotational::rotated_block(&k1, &rot[c], a, a, w);
                for q in 0..9 {
                    want[nodes[a] as usize][q] += rb[q] - w * k1[(3 * a + q / 3, 3 * a + q % 3)];
                }
            }
        }
        let scale = want.iter().flatten().fold(0.0f64, |m, x| m.max(x.abs()));
        for (g, w) in got.iter().flatten().zip(want.iter().flatten()) {
            assert!((g - w).abs() <= 1e-12 * scale, "{g} vs {w}");
        }
    }

    #[test]
    fn rotated_matrix_free_equals_assembled_rotated_tangent() {
        let p = BodyParams { max_level: 3, root: Some(RootCube { origin: [0.0; 3], size: 1.0 }), ..Default::default() };
        let body = Arc::new(Body::new(FillSource::Box { lo: [0.0; 3], hi: [0.93, 0.61, 0.47] }, &p).unwrap());
        let mut sim = Simulation::new(body.clone(), Material::default()).unwrap();
        sim.set_law(Law::Corotational);
        let n = sim.dofs();
        let u: Vec<f64> = (0..n).map(|i| 0.05 * ((i as f64) * 0.37).sin()).collect();
        sim.linearize(&u);
        let lin = sim.lin.as_ref().unwrap();
        let x: Vec<f64> = (0..n).map(|i| ((i as f64) * 1.3).cos()).collect();
        let mut y = vec![0.0; n];
        sim.apply_tangent_combined(lin, 0.7, 2.0, &x, &mut y);
        let t = sim.assemble_rotated(&lin.rotations);
        let mut want = vec![0.0; n];
        sim.ops.stiffness.apply_combined(&[(2.0, &t), (0.7, &sim.ops.mass)], &x, &mut want);
        let err = norm(&y.iter().zip(&want).map(|(a, b)| a - b).collect::<Vec<_>>()) / norm(&want);
        assert!(err < 1e-12, "{err}");
    }
}
