//! Evaluating a law over the cells of the discretization: forces, energy, rotations,
//! tangents, and the linearisations built from them.
//!
//! Cells are processed level by level (the cells of one level share their side `h`);
//! on adaptive leaves the DOF displacement is expanded to the corner nodes first, each
//! cell works on its corners, and the corner forces are restricted back (`f = Eᵀ f_c`).
//! A condensed leaf's corotational force is `R K_c (Rᵀ (X + u) − X)` with its own `K_c`;
//! the Neo-Hookean law integrates every leaf with its fill ratio.

use super::{Law, Linearization, Simulation};
use crate::assembly::coarse_material::{CondensedCell, LeafMatrices};
use crate::assembly::scatter as scatter_element;
use crate::discretization::Discretization;
use crate::fem::corotational;
use crate::fem::hex8::ElementMatrix;
use crate::fem::neo_hookean::{self, NeoHookean};
use crate::solver::cg::Preconditioner;
use rayon::prelude::*;
use std::borrow::Cow;
use std::ops::Range;

/// Gathers the 24 nodal values of a cell.
#[inline]
pub(super) fn cell_values(nodes: &[u32; 8], u: &[f64]) -> [f64; 24] {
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

/// Cells whose rotations are computed together (see `corotational::cell_rotations`; a
/// group iterates until its slowest lane has converged).
const ROTATION_LANES: usize = 8;

/// Cells evaluated in parallel per chunk, then scattered serially (bounded memory).
const CHUNK: usize = 2048;

/// Up to this many cells, forces without an assembled tangent are evaluated for all cells
/// at once (~280 bytes per cell) and gathered per node in parallel; same bits as the
/// chunked serial scatter.
const PARALLEL_SCATTER_CELLS: usize = 1 << 18;

/// How one cell's law is weighted: its side, its scaled stiffness weight `w = fill h` of
/// its material's unit stiffness `k1`, its fill ratio and Neo-Hookean parameters (the
/// fill-weighted mean of its materials'), or its own condensed matrices.
#[derive(Clone, Copy)]
pub(crate) struct CellLaw<'a> {
    pub h: f64,
    pub weight: f64,
    pub fill: f64,
    pub own: Option<&'a CondensedCell>,
    pub k1: &'a ElementMatrix,
    pub nh: NeoHookean,
}

impl<'a> CellLaw<'a> {
    /// The stiffness the corotational law rotates and its weight.
    #[inline]
    fn stiffness(&self) -> (&'a ElementMatrix, f64) {
        match self.own {
            None => (self.k1, self.weight),
            Some(own) => (&own.k, 1.0),
        }
    }
}

impl Simulation {
    /// The law weighting of every cell, as a function of the cell (see [`CellLaw`]).
    pub(crate) fn cell_law<'s>(&'s self) -> impl Fn(usize) -> CellLaw<'s> + Sync + 's {
        let body = &self.body;
        let fine_h = body.cell_size(body.max_level());
        let fine_fill = &body.octree.levels[body.max_level() as usize].fill;
        let uniform = self.disc.is_uniform();
        let disc = &self.disc;
        let matrices = &self.cell_matrices;
        let elements = &self.cell_materials.elements;
        let nhs: Vec<NeoHookean> = elements.iter().map(|e| NeoHookean::from_lame(e.lambda, e.mu)).collect();
        move |c| {
            if uniform {
                return CellLaw { h: fine_h, weight: fine_fill[c] * fine_h, fill: fine_fill[c], own: None, k1: &elements[0].k1, nh: nhs[0] };
            }
            let h = body.cell_size(disc.cell(c).level);
            match &matrices[c] {
                LeafMatrices::Scaled { k_scale, material, .. } => {
                    let m = *material as usize;
                    CellLaw { h, weight: *k_scale, fill: k_scale / h, own: None, k1: &elements[m].k1, nh: nhs[m] }
                }
                LeafMatrices::Own(own) => {
                    CellLaw { h, weight: 1.0, fill: disc.cell_fill(c), own: Some(own), k1: &elements[0].k1, nh: NeoHookean::from_lame(own.lame.0, own.lame.1) }
                }
            }
        }
    }

    /// The corner values of a DOF vector (borrowed where they are the same).
    pub(crate) fn corner_values<'a>(&self, u: &'a [f64]) -> Cow<'a, [f64]> {
        if self.disc.is_uniform() {
            Cow::Borrowed(u)
        } else {
            let mut c = vec![0.0; 3 * self.disc.corner_nodes()];
            self.disc.expand(u, &mut c);
            Cow::Owned(c)
        }
    }

    /// DOF forces from corner forces.
    fn dof_values(&self, corner: Vec<f64>) -> Vec<f64> {
        if self.disc.is_uniform() {
            corner
        } else {
            let mut f = vec![0.0; 3 * self.disc.dof_nodes()];
            self.disc.restrict(&corner, &mut f);
            f
        }
    }

    /// Adds `s E` (a cell's 24×24 matrix) into the tangent values `t` in the pattern of
    /// `K`: through the scatter map on the uniform level, through the corners' expansions
    /// on adaptive leaves.
    fn scatter_cell(&self, t: &mut [[f64; 9]], c: usize, e: &ElementMatrix, s: f64) {
        if self.disc.is_uniform() {
            return scatter_element(t, &self.ops.assembled().cell_blocks[c], e, s);
        }
        let mesh = self.disc.mesh().expect("adaptive");
        let k = &self.ops.assembled().stiffness;
        let corners = &self.disc.cells()[c];
        for a in 0..8 {
            for (i, wi) in mesh.expansion(corners[a] as usize) {
                for b in 0..8 {
                    for (j, wj) in mesh.expansion(corners[b] as usize) {
                        let blk = &mut t[k.block_index(i as usize, j as usize).expect("a leaf's DOFs are coupled") as usize];
                        let w = s * wi * wj;
                        for p in 0..3 {
                            for q in 0..3 {
                                blk[3 * p + q] += w * e[(3 * a + p, 3 * b + q)];
                            }
                        }
                    }
                }
            }
        }
    }

    /// Evaluates the law at `u`: force, energy, inverted cells, rotations and (when
    /// `assemble`) the assembled tangent. `u` must be finite.
    pub(crate) fn evaluate(&self, law: Law, u: &[f64], assemble: bool) -> Linearization {
        self.evaluate_with(law, u, assemble, true)
    }

    /// As [`evaluate`](Self::evaluate). `project = true`: the default tangents (projected
    /// Neo-Hookean, `R K Rᵀ` corotational); `false`: the exact ones (Neo-Hookean Hessian,
    /// symmetrised consistent corotational tangent, assembled when `assemble`), possibly
    /// indefinite.
    pub(crate) fn evaluate_with(&self, law: Law, u: &[f64], assemble: bool, project: bool) -> Linearization {
        let cells = self.disc.cells();
        let cell_law = self.cell_law();
        let uc = self.corner_values(u);
        let u: &[f64] = &uc;
        let mut force = vec![0.0; u.len()];
        let mut rotations = if law == Law::Corotational { vec![[0.0; 9]; cells.len()] } else { Vec::new() };
        let mut tangent = if assemble { Some(vec![[0.0; 9]; self.ops.assembled().mass.len()]) } else { None };
        let mut energy = 0.0;
        let mut inverted = 0;
        let groups = self.disc.groups();
        if !assemble && law != Law::NeoHookean && cells.len() <= PARALLEL_SCATTER_CELLS && self.ops.node_cells_ptr.len() == u.len() / 3 + 1 {
            // All cells at once, then the force gathered per node in parallel over the node →
            // cell incidence (cells in increasing order: the bits of the serial scatter below).
            let n_cells = cells.len();
            let mut cell_rot = vec![[0.0; 9]; n_cells];
            let mut cell_strain = vec![0.0; n_cells];
            let mut cell_force = vec![[0.0; 24]; n_cells];
            let mut cell_energy = vec![0.0; n_cells];
            let mut cell_inverted = vec![false; n_cells];
            for (_, range) in &groups {
                let r = range.clone();
                // Rotations ROTATION_LANES cells at a time (the bits of one at a time, faster),
                // every cell's results written in place.
                cell_rot[r.clone()]
                    .par_chunks_mut(ROTATION_LANES)
                    .zip(cell_strain[r.clone()].par_chunks_mut(ROTATION_LANES))
                    .zip(cell_force[r.clone()].par_chunks_mut(ROTATION_LANES))
                    .zip(cell_energy[r.clone()].par_chunks_mut(ROTATION_LANES))
                    .zip(cell_inverted[r.clone()].par_chunks_mut(ROTATION_LANES))
                    .enumerate()
                    .with_min_len(16)
                    .for_each(|(g, ((((rot, st), frc), en), inv))| {
                        let (lo, m) = (r.start + g * ROTATION_LANES, rot.len());
                        let h = cell_law(lo).h;
                        let uc: [[f64; 24]; ROTATION_LANES] = std::array::from_fn(|l| cell_values(&cells[lo + l.min(m - 1)], u));
                        let frames = corotational::cell_rotations(&uc, h);
                        for l in 0..m {
                            let (k, w) = cell_law(lo + l).stiffness();
                            let (rr, f, e) = corotational::element_with_rotation(k, &uc[l], h, w, &frames[l].rotation);
                            rot[l] = rr;
                            st[l] = frames[l].strain;
                            frc[l] = f;
                            en[l] = e;
                            inv[l] = frames[l].inverted;
                        }
                    });
            }
            let (nc, ptr) = (&self.ops.node_cells, &self.ops.node_cells_ptr);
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
            let force = self.dof_values(force);
            return Linearization { rotations, tangent, force, energy, inverted, version: 0, matrix_tangent: false, node_rotations: Vec::new(), strain };
        }
        for (level, range) in &groups {
            let h = self.body.cell_size(*level);
            let grads = neo_hookean::gauss_gradients(h);
            let mut start = range.start;
            while start < range.end {
                let end = (start + CHUNK).min(range.end);
                let evals: Vec<CellEval> = (start..end)
                    .into_par_iter()
                    .map(|c| {
                        let uc = cell_values(&cells[c], u);
                        let cl = cell_law(c);
                        match law {
                            Law::Corotational | Law::Linear => {
                                let (k, w) = cl.stiffness();
                                let (rotation, inverted) = corotational::cell_rotation(&uc, h);
                                let (rotation, force, energy) = corotational::element_with_rotation(k, &uc, h, w, &rotation);
                                let tangent = (assemble && !project).then(|| Box::new(corotational::consistent_tangent(k, &uc, h, w, false)));
                                CellEval { rotation, force, energy, inverted, tangent }
                            }
                            Law::NeoHookean => {
                                let s = neo_hookean::element(&cl.nh, &grads, &uc, h, cl.fill, assemble, project);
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
                        match &e.tangent {
                            Some(kt) => self.scatter_cell(t, c, kt, 1.0),
                            None => self.scatter_rotated(t, c, &e.rotation),
                        }
                    }
                }
                start = end;
            }
        }
        let force = self.dof_values(force);
        Linearization { rotations, tangent, force, energy, inverted, version: 0, matrix_tangent: law == Law::Corotational && !project && assemble, node_rotations: Vec::new(), strain: Vec::new() }
    }

    /// Adds cell `c`'s rotated stiffness `R K_c Rᵀ` into the tangent values `t`.
    fn scatter_rotated(&self, t: &mut [[f64; 9]], c: usize, r: &[f64; 9]) {
        self.scatter_rotated_with(&self.cell_law(), t, c, r)
    }

    fn scatter_rotated_with<'s>(&'s self, cell_law: &impl Fn(usize) -> CellLaw<'s>, t: &mut [[f64; 9]], c: usize, r: &[f64; 9]) {
        let (k, w) = cell_law(c).stiffness();
        if self.disc.is_uniform() {
            let blocks = &self.ops.assembled().cell_blocks[c];
            for a in 0..8 {
                for b in 0..8 {
                    let blk = corotational::rotated_block(k, r, a, b, w);
                    let dst = &mut t[blocks[8 * a + b] as usize];
                    for q in 0..9 {
                        dst[q] += blk[q];
                    }
                }
            }
            return;
        }
        let mut e = ElementMatrix::zeros();
        for a in 0..8 {
            for b in 0..8 {
                let blk = corotational::rotated_block(k, r, a, b, w);
                for p in 0..3 {
                    for q in 0..3 {
                        e[(3 * a + p, 3 * b + q)] = blk[3 * p + q];
                    }
                }
            }
        }
        self.scatter_cell(t, c, &e, 1.0);
    }

    /// Cells with `det F ≤ 0` at a Gauss point at `u` (the Neo-Hookean count of
    /// [`evaluate`](Self::evaluate), without forces).
    pub(crate) fn inverted_cells_at(&self, u: &[f64]) -> usize {
        let cells = self.disc.cells();
        let uc = self.corner_values(u);
        self.disc
            .groups()
            .into_iter()
            .map(|(level, range)| {
                let grads = neo_hookean::gauss_gradients(self.body.cell_size(level));
                range.into_par_iter().filter(|&c| neo_hookean::min_jacobian(&grads, &cell_values(&cells[c], &uc)) <= 0.0).count()
            })
            .sum()
    }

    /// The corotational rotations, strains and inverted count at `u` (see
    /// [`cell_rotations_into`]).
    #[cfg(test)]
    pub(crate) fn cell_rotations_at(&self, u: &[f64]) -> (Vec<[f64; 9]>, Vec<f64>, usize) {
        let (mut rotations, mut strain) = (Vec::new(), Vec::new());
        let inverted = cell_rotations_into(&self.disc, &self.corner_values(u), &mut rotations, &mut strain);
        (rotations, strain, inverted)
    }
}

/// The corotational cell rotations at the corner values `u`, their strains and the
/// number of inverted cells: the ones of [`Simulation::evaluate`] (the same bits), without
/// the forces, into `rotations` and `strain` (resized; their storage reused).
pub(crate) fn cell_rotations_into(disc: &Discretization, u: &[f64], rotations: &mut Vec<[f64; 9]>, strain: &mut Vec<f64>) -> usize {
    let cells = disc.cells();
    rotations.resize(cells.len(), [0.0; 9]);
    strain.resize(cells.len(), 0.0);
    let body = disc.body();
    disc.groups()
        .into_iter()
        .map(|(level, r): (u32, Range<usize>)| {
            let h = body.cell_size(level);
            rotations[r.clone()]
                .par_chunks_mut(ROTATION_LANES)
                .zip(strain[r.clone()].par_chunks_mut(ROTATION_LANES))
                .enumerate()
                .with_min_len(16)
                .map(|(g, (rot, st))| {
                    let (lo, m) = (r.start + g * ROTATION_LANES, rot.len());
                    let uc: [[f64; 24]; ROTATION_LANES] = std::array::from_fn(|l| cell_values(&cells[lo + l.min(m - 1)], u));
                    let frames = corotational::cell_rotations(&uc, h);
                    let mut inverted = 0;
                    for l in 0..m {
                        (rot[l], st[l]) = (frames[l].rotation, frames[l].strain);
                        inverted += frames[l].inverted as usize;
                    }
                    inverted
                })
                .sum::<usize>()
        })
        .sum()
}

/// `z = R̄ P(R̄ᵀ r)` with per-node rotations `R̄` (see
/// [`TangentPreconditioner::Corotated`](super::TangentPreconditioner::Corotated)).
pub(crate) struct RotatedPreconditioner<'a, P: Preconditioner> {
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

impl Simulation {
    /// Linearises the law at `u` (stored; every operator then uses its tangent).
    pub(crate) fn linearize(&mut self, u: &[f64]) {
        self.linearize_with(u, true)
    }

    /// The linearisation of a time step: [`linearize`](Self::linearize), except for the
    /// corotational law with the matrix-free tangent, whose force comes from the rotated
    /// matrix-free kernel ([`MatrixFreeOperator::corotational_force`]: no per-cell force
    /// array to gather, the cells in the kernel's cache-friendly order) and whose energy is
    /// not evaluated (NaN; a step does not need it).
    pub(crate) fn linearize_for_step(&mut self, u: &[f64]) {
        if self.law != Law::Corotational || self.needs_assembled_tangent() {
            return self.linearize(u);
        }
        // (The previous linearisation's arrays are reused: every entry is overwritten.)
        let (mut rotations, mut strain, mut force) = match self.lin.take() {
            Some(old) => (old.rotations, old.strain, old.force),
            None => Default::default(),
        };
        let inverted = cell_rotations_into(&self.disc, &self.corner_values(u), &mut rotations, &mut strain);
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
    pub(crate) fn linearize_with(&mut self, u: &[f64], project: bool) {
        let assemble = self.needs_assembled_tangent() || !project;
        let mut lin = self.evaluate_with(self.law, u, assemble, project);
        if self.law == Law::Corotational && self.rotates_nodes() {
            lin.node_rotations = self.node_rotations(&lin.rotations);
        }
        self.lin_version += 1;
        lin.version = self.lin_version;
        self.lin = Some(lin);
    }

    /// Per-node rotations: polar factor of the sum of the adjacent cells' rotations;
    /// identity where any axis of the node is fixed.
    pub(crate) fn node_rotations(&self, cell_rot: &[[f64; 9]]) -> Vec<[f64; 9]> {
        let n = self.disc.dof_nodes();
        let disc = &self.disc;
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
                let v = disc.dof_corner(i);
                for &e in &nc[ptr[v] as usize..ptr[v + 1] as usize] {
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

    /// [`rotated_diagonal_change_at`](Self::rotated_diagonal_change_at) of every node.
    #[cfg(test)]
    pub(crate) fn rotated_diagonal_change(&self, rotations: &[[f64; 9]]) -> Vec<[f64; 9]> {
        let change = self.rotated_diagonal_change_at(rotations);
        (0..self.disc.dof_nodes()).into_par_iter().with_min_len(256).map(change).collect()
    }

    /// The corotated levels' inputs of the current linearisation, as a function of the node
    /// `i` (evaluated by the pass that uses it):
    /// `Σ_c w_c (R_c K1_aa R_cᵀ − K1_aa)` over its cells `c` (corner `a`), `w_c = fill_c h`.
    ///
    /// A corner block of the unit cube's stiffness is `K1_aa = α I + β s_a s_aᵀ` (`s_a` the
    /// corner's sign vector, by the cube's reflection symmetries), so its rotated change is
    /// `β ((R s_a)(R s_a)ᵀ − s_a s_aᵀ)`: nine multiply-adds per cell corner.
    pub(crate) fn rotated_diagonal_change_at<'a>(&'a self, rotations: &'a [[f64; 9]]) -> impl Fn(usize) -> [f64; 9] + Sync + 'a {
        let l = self.body.max_level();
        let h = self.body.cell_size(l);
        let fill = &self.body.octree.levels[l as usize].fill;
        // (The operator's `K1`, not integrated again.)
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

    /// Values of the current stiffness (tangent) in the pattern of `K`: the linear `K`,
    /// the assembled tangent, or the rotated matrix assembled on demand.
    pub(crate) fn stiffness_values(&self) -> Cow<'_, Vec<[f64; 9]>> {
        match self.current_lin() {
            None => Cow::Borrowed(&self.ops.assembled().stiffness.vals),
            Some(lin) => match &lin.tangent {
                Some(t) => Cow::Borrowed(t),
                None => Cow::Owned(self.assemble_rotated(&lin.rotations)),
            },
        }
    }

    pub(crate) fn assemble_rotated(&self, rotations: &[[f64; 9]]) -> Vec<[f64; 9]> {
        let cell_law = self.cell_law();
        let mut t = vec![[0.0; 9]; self.ops.assembled().mass.len()];
        for (c, r) in rotations.iter().enumerate() {
            self.scatter_rotated_with(&cell_law, &mut t, c, r);
        }
        t
    }

    /// `y = c_m M x + c_k K_T x` with the current tangent (no springs).
    pub(crate) fn apply_tangent_combined(&self, lin: &Linearization, cm: f64, ck: f64, x: &[f64], y: &mut [f64]) {
        match (&lin.tangent, self.law) {
            (_, Law::Corotational) if !lin.matrix_tangent => self.matrix_free.apply_rotated(ck, cm, &lin.rotations, x, y),
            (Some(t), _) => {
                if cm != 0.0 {
                    self.ops.assembled().stiffness.apply_combined(&[(ck, t), (cm, &self.ops.assembled().mass)], x, y)
                } else {
                    self.ops.assembled().stiffness.apply_combined(&[(ck, t)], x, y)
                }
            }
            (None, _) => self.matrix_free.apply_combined(ck, cm, x, y),
        }
    }

    /// Elastic force of the current law at `u` plus the spring stiffness part `K_s u`.
    pub(crate) fn internal_force(&self, u: &[f64]) -> Vec<f64> {
        let mut y = vec![0.0; u.len()];
        if self.nonlinear() {
            y = self.evaluate(self.law, u, false).force;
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
            self.evaluate(self.law, &self.u, false).energy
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
            self.evaluate(self.law, u, false).force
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
        self.evaluate(law, &self.u, false).inverted
    }
}
