//! Assembly on a leaf mesh: a leaf's element matrix `E` adds `Σ_ab w_ai E_ab w_bj` to the
//! block `(i, j)` of the free DOFs `i, j` of its corners' expansions (hanging corners
//! spread over the free nodes they interpolate).

use super::coarse_material::LeafMatrices;
use super::BlockSparseMatrix;
use crate::discretization::{AdaptiveMesh, Expansion};
use crate::fem::hex8::{ElementMatrix, ReferenceElement};
use rayon::prelude::*;

/// Block pattern on the free nodes: every pair of free nodes in one leaf's expansion.
pub fn leaf_pattern(mesh: &AdaptiveMesh) -> (BlockSparseMatrix, Vec<Vec<u32>>) {
    let n = mesh.free_count();
    let leaf_dofs: Vec<Vec<u32>> = mesh
        .leaf_corners
        .par_iter()
        .map(|corners| {
            let mut d: Vec<u32> = corners.iter().flat_map(|&v| mesh.expansion(v as usize).map(|e| e.0)).collect();
            d.sort_unstable();
            d.dedup();
            d
        })
        .collect();
    let pairs: Vec<u64> = leaf_dofs.par_iter().flat_map_iter(|d| d.iter().flat_map(move |&a| d.iter().map(move |&b| ((a as u64) << 32) | b as u64))).collect();
    (BlockSparseMatrix::from_pairs(n, pairs), leaf_dofs)
}

/// Assembles stiffness and mass on the free DOFs (one pattern, two value arrays) and
/// the mass carried by each free node (`∫ N_i ρ dV`, which weighs gravity). A scaled
/// leaf of material `m` scales `elements[m]`.
pub fn assemble_leaves(mesh: &AdaptiveMesh, matrices: &[LeafMatrices], elements: &[ReferenceElement]) -> (BlockSparseMatrix, Vec<[f64; 9]>, Vec<f64>) {
    let (mut k, leaf_dofs) = leaf_pattern(mesh);
    let mut m = vec![[0.0; 9]; k.vals.len()];
    let mut node_mass = vec![0.0; mesh.free_count()];
    // Rows are independent: gather, per free row, the contributions of its leaves in
    // a fixed order (leaf index), so the sums do not depend on the thread count.
    let nfree = mesh.free_count();
    let mut row_leaves: Vec<Vec<u32>> = vec![Vec::new(); nfree];
    for (l, d) in leaf_dofs.iter().enumerate() {
        for &i in d {
            row_leaves[i as usize].push(l as u32);
        }
    }
    let row_ptr = k.row_ptr.clone();
    let cols = k.cols.clone();
    let corner_exp: Vec<[Expansion; 8]> = mesh.leaf_corners.par_iter().map(|c| std::array::from_fn(|a| mesh.expansion(c[a] as usize).collect())).collect();
    let rows: Vec<(Vec<[f64; 9]>, Vec<[f64; 9]>, f64)> = (0..nfree)
        .into_par_iter()
        .map(|i| {
            let (ra, rb) = (row_ptr[i] as usize, row_ptr[i + 1] as usize);
            let rc = &cols[ra..rb];
            let mut kr = vec![[0.0; 9]; rb - ra];
            let mut mr = vec![[0.0; 9]; rb - ra];
            let mut mass = 0.0;
            for &l in &row_leaves[i] {
                let l = l as usize;
                let ce = &corner_exp[l];
                let (ke, me, ks, ms): (&ElementMatrix, &ElementMatrix, f64, f64) = match &matrices[l] {
                    LeafMatrices::Scaled { k_scale, m_scale, material } => {
                        let re = &elements[*material as usize];
                        (&re.k1, &re.m1, *k_scale, *m_scale)
                    }
                    LeafMatrices::Own(c) => (&c.k, &c.m, 1.0, 1.0),
                };
                let cm = matrices[l].corner_mass();
                for a in 0..8 {
                    let Some(wi) = ce[a].iter().find(|e| e.0 == i as u32).map(|e| e.1) else { continue };
                    mass += wi * cm[a];
                    for b in 0..8 {
                        for &(j, wj) in &ce[b] {
                            let pos = rc.binary_search(&j).expect("pattern has the pair");
                            let w = wi * wj;
                            for p in 0..3 {
                                for q in 0..3 {
                                    kr[pos][3 * p + q] += w * ks * ke[(3 * a + p, 3 * b + q)];
                                    mr[pos][3 * p + q] += w * ms * me[(3 * a + p, 3 * b + q)];
                                }
                            }
                        }
                    }
                }
            }
            (kr, mr, mass)
        })
        .collect();
    for (i, (kr, mr, mass)) in rows.into_iter().enumerate() {
        let ra = row_ptr[i] as usize;
        k.vals[ra..ra + kr.len()].copy_from_slice(&kr);
        m[ra..ra + mr.len()].copy_from_slice(&mr);
        node_mass[i] = mass;
    }
    (k, m, node_mass)
}
