//! Stiffness and mass of the fine cells, `K = Σ_c fill_c h K_e(1)` and
//! `M = Σ_c fill_c ρ h³ M_e(1)`, in one shared block pattern.

use super::bsr::BlockSparseMatrix;
use super::coarse_material::LeafMatrices;
use crate::discretization::Discretization;
use std::sync::{Arc, OnceLock};
use crate::fem::hex8::{ElementMatrix, ReferenceElement};
use crate::fem::Material;
use crate::body::Body;

/// Assembled fine-level operators sharing one pattern.
#[derive(Debug, Clone)]
pub struct Operators {
    /// Pattern (its `vals` hold `K`).
    pub stiffness: BlockSparseMatrix,
    /// Mass values in the same pattern.
    pub mass: Vec<[f64; 9]>,
    /// Per fine cell, the block index of each node pair `8a + b`.
    pub cell_blocks: Vec<[u32; 64]>,
    /// Node → cell incidence (CSR): the entries `8c + a` (node `a` of cell `c`) of node `n`
    /// are `node_cells[node_cells_ptr[n]..node_cells_ptr[n + 1]]`, in increasing `c`.
    /// Per-node sums over the incident cells in this order have the bits of a serial
    /// scatter over the cells in order, and can run in parallel over the nodes.
    pub node_cells: Vec<u32>,
    pub node_cells_ptr: Vec<u32>,
    /// Mass carried by each DOF node, `m_i = ∫ N_i ρ dV` (gravity per unit acceleration).
    pub node_mass: Vec<f64>,
}

impl Operators {
    /// Assembles `K` and `M` for a homogeneous material.
    pub fn assemble(body: &Body, material: &Material) -> Self {
        let n = body.node_count();
        let (mut k, cell_blocks) = BlockSparseMatrix::from_cells(n, body.cell_nodes());
        let (lambda, mu) = material.lame();
        let re = ReferenceElement::new(lambda, mu);
        let l = body.max_level();
        let h = body.cell_size(l);
        let fill = &body.octree.levels[l as usize].fill;
        let mut mass = vec![[0.0; 9]; k.vals.len()];
        for (c, blocks) in cell_blocks.iter().enumerate() {
            scatter(&mut k.vals, blocks, &re.k1, fill[c] * h);
            scatter(&mut mass, blocks, &re.m1, fill[c] * material.density * h * h * h);
        }
        let (node_cells, node_cells_ptr) = node_cell_incidence(n, body.cell_nodes());
        Self { stiffness: k, mass, cell_blocks, node_cells, node_cells_ptr, node_mass: fine_node_mass(body, material.density) }
    }

    /// Assembles `K`, `M` and the node masses of a discretization with per-cell matrices
    /// (`matrices`, ignored on the uniform level: [`assemble`](Self::assemble)). On
    /// adaptive leaves the pattern is the DOF nodes' ([`leaf_pattern`](super::leaf_pattern)),
    /// there is no per-cell scatter map (`cell_blocks` is empty: cells assemble through
    /// their corners' expansions) and the node → cell incidence is the corner nodes'.
    /// `materials[m]` is the material of the scaled leaves of index `m` (the uniform level
    /// has one material, `materials[0]`).
    pub fn for_discretization(disc: &Discretization, materials: &[Material], matrices: &[LeafMatrices]) -> Self {
        let Some(mesh) = disc.mesh() else { return Self::assemble(disc.body(), &materials[0]) };
        let elements: Vec<ReferenceElement> = materials.iter().map(|m| {
            let (lambda, mu) = m.lame();
            ReferenceElement::new(lambda, mu)
        }).collect();
        let (stiffness, mass, node_mass) = super::assemble_leaves(mesh, matrices, &elements);
        let (node_cells, node_cells_ptr) = node_cell_incidence(disc.corner_nodes(), disc.cells());
        Self { stiffness, mass, cell_blocks: Vec::new(), node_cells, node_cells_ptr, node_mass }
    }

    /// Bytes held (pattern, K, M, scatter map).
    pub fn bytes(&self) -> usize {
        self.stiffness.bytes() + self.mass.len() * 72 + self.cell_blocks.len() * 256 + 4 * (self.node_cells.len() + self.node_cells_ptr.len()) + 8 * self.node_mass.len()
    }
}

/// Node → cell incidence of `cells` (see [`Operators::node_cells`]), by a counting sort
/// over the cells in order.
pub fn node_cell_incidence(nodes: usize, cells: &[[u32; 8]]) -> (Vec<u32>, Vec<u32>) {
    let mut ptr = vec![0u32; nodes + 1];
    for c in cells {
        for &a in c {
            ptr[a as usize + 1] += 1;
        }
    }
    for i in 0..nodes {
        ptr[i + 1] += ptr[i];
    }
    let mut next: Vec<u32> = ptr[..nodes].to_vec();
    let mut out = vec![0u32; 8 * cells.len()];
    for (c, nodes_of_c) in cells.iter().enumerate() {
        for (a, &n) in nodes_of_c.iter().enumerate() {
            out[next[n as usize] as usize] = (8 * c + a) as u32;
            next[n as usize] += 1;
        }
    }
    (out, ptr)
}

/// Adds `s · E` into the blocks of one cell.
pub fn scatter(vals: &mut [[f64; 9]], blocks: &[u32; 64], e: &ElementMatrix, s: f64) {
    for a in 0..8 {
        for b in 0..8 {
            let blk = &mut vals[blocks[8 * a + b] as usize];
            for p in 0..3 {
                for q in 0..3 {
                    blk[3 * p + q] += s * e[(3 * a + p, 3 * b + q)];
                }
            }
        }
    }
}

/// `m_a = Σ_c fill_c ρ h³ / 8` over the fine cells of node `a`.
fn fine_node_mass(body: &Body, density: f64) -> Vec<f64> {
    let l = body.max_level();
    let h = body.cell_size(l);
    let fill = &body.octree.levels[l as usize].fill;
    let mut m = vec![0.0; body.node_count()];
    for (c, nodes) in body.cell_nodes().iter().enumerate() {
        let w = fill[c] * density * h * h * h / 8.0;
        for &a in nodes {
            m[a as usize] += w;
        }
    }
    m
}

/// What a simulation keeps of its operators: the node masses and the node → cell
/// incidence; the assembled `K`, `M` and scatter map are built on first use
/// ([`assembled`](Self::assembled): a preconditioner or law that needs matrices, a direct
/// solve, an export) and kept from then on. The default corotational multigrid step never
/// builds them: memory follows the cells, not the fine matrix.
#[derive(Debug)]
pub struct LazyOperators {
    /// Node → cell incidence of the corner nodes (see [`Operators::node_cells`]).
    pub node_cells: Vec<u32>,
    pub node_cells_ptr: Vec<u32>,
    /// Mass carried by each DOF node (see [`Operators::node_mass`]).
    pub node_mass: Vec<f64>,
    assembled: OnceLock<Operators>,
    disc: Discretization,
    materials: Vec<Material>,
    matrices: Arc<Vec<LeafMatrices>>,
}

impl LazyOperators {
    /// `materials` as in [`Operators::for_discretization`].
    pub fn new(disc: &Discretization, materials: &[Material], matrices: Arc<Vec<LeafMatrices>>) -> Self {
        if let Some(mesh) = disc.mesh() {
            // (Adaptive leaves: the node masses come with the assembly, which is small.)
            let _ = mesh;
            let ops = Operators::for_discretization(disc, materials, &matrices);
            let (node_cells, node_cells_ptr, node_mass) = (ops.node_cells.clone(), ops.node_cells_ptr.clone(), ops.node_mass.clone());
            let assembled = OnceLock::new();
            let _ = assembled.set(ops);
            return Self { node_cells, node_cells_ptr, node_mass, assembled, disc: disc.clone(), materials: materials.to_vec(), matrices };
        }
        let body = disc.body();
        let (node_cells, node_cells_ptr) = node_cell_incidence(body.node_count(), body.cell_nodes());
        let node_mass = fine_node_mass(body, materials[0].density);
        Self { node_cells, node_cells_ptr, node_mass, assembled: OnceLock::new(), disc: disc.clone(), materials: materials.to_vec(), matrices }
    }

    /// The assembled operators (built now if they were not).
    pub fn assembled(&self) -> &Operators {
        self.assembled.get_or_init(|| Operators::for_discretization(&self.disc, &self.materials, &self.matrices))
    }

    /// Whether the assembled operators exist.
    pub fn is_assembled(&self) -> bool {
        self.assembled.get().is_some()
    }

    /// Bytes held (the assembled operators where built).
    pub fn bytes(&self) -> usize {
        4 * (self.node_cells.len() + self.node_cells_ptr.len()) + 8 * self.node_mass.len() + self.assembled.get().map_or(0, |o| o.bytes())
    }
}
