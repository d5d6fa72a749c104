//! Stiffness and mass of the fine cells, `K = Σ_c fill_c h K_e(1)` and
//! `M = Σ_c fill_c ρ h³ M_e(1)`, in one shared block pattern.

use super::bsr::BlockSparseMatrix;
use crate::fem::hex8::{ElementMatrix, ReferenceElement};
use crate::fem::Material;
use crate::geometry::octree::Body;

/// Assembled fine-level operators sharing one pattern.
#[derive(Debug, Clone)]
pub struct Operators {
    /// Pattern (its `vals` hold `K`).
    pub stiffness: BlockSparseMatrix,
    /// Mass values in the same pattern.
    pub mass: Vec<[f64; 9]>,
    /// Per fine cell, the block index of each node pair `8a + b`.
    pub cell_blocks: Vec<[u32; 64]>,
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
        Self { stiffness: k, mass, cell_blocks }
    }

    /// Bytes held (pattern, K, M, scatter map).
    pub fn bytes(&self) -> usize {
        self.stiffness.bytes() + self.mass.len() * 72 + self.cell_blocks.len() * 256
    }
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
