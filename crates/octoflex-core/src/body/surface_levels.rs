//! [`SurfaceLevels`]: the body's embedded surface at every level of the hierarchy, from the
//! displacement field truncated at that level: the per-body precomputation, the pyramid,
//! the surface at one level and the per-vertex error bounds. The rendering level `N_Rend`
//! (`crate::render`) chooses among these levels per vertex for a camera.
//!
//! **Level-`L` field.** Every solver returns nodal displacements `u` on the fine nodes.
//! The level-`L` vertex values `ũ_L` live on `V_L`, the corners of the active level-`L`
//! cells, and are built bottom-up (a *pyramid*, O(vertices), no coefficient vector):
//!
//! ```text
//! ũ_Nmax = u
//! ũ_l[v] = ũ_{l+1}[v]                     if v ∈ V_{l+1}   (injection)
//! ũ_l[v] = Σ_j α_j ũ_{l+1}[j]              otherwise        (affine extension)
//! ```
//!
//! A vertex of `V_l` that is a fine node is in every `V_{l'}`, `l' ≥ l` (a fine cell at
//! that corner has an active ancestor at each level with the vertex as a corner), so the
//! injection chain reaches `u` itself: on fine nodes `ũ_l = u`, which is the hierarchical
//! truncation (the interpolating hierarchical coefficients `d_l = ũ_l − P_l ũ_{l−1}` of
//! levels `> L` are dropped). Vertices of `V_l` outside the material (corners of partly
//! filled coarse cells that are not in `V_{l+1}`) get the weighted least-squares affine fit
//! of the nearest `V_{l+1}` values (the 3×3×3 block at level-`(l+1)` spacing around them,
//! or, when those do not span 3-D, all of the closed active level-`l` cells around them):
//! `α_j = w_j m_jᵀ N⁻¹ e₀`, `m_j = [1, (x_j − x_v)/h]`, `N = Σ w_j m_j m_jᵀ`,
//! `w_j = 1/(1 + |x_j − x_v|²/h²)`. `Σ α_j = 1` and `Σ α_j (x_j − x_v) = 0`, so an affine
//! `u` is reproduced exactly at every level (by induction over the levels), and the values
//! are shared per vertex, so the level-`L` field is continuous across cells.
//!
//! A surface vertex at level `L` is `x + Σ_a φ_a(ξ_L) ũ_L[corner_a]`, trilinear in the
//! level-`L` ancestor of its fine cell; at `L = Nmax` this is the full surface, bit for bit.
//!
//! **Error bound.** Within a level-`l` cell, `field_l − field_{l−1}` is the trilinear
//! interpolation of the details `d_l` at the cell's 8 corners, so
//! `|field_Nmax(x) − field_L(x)| ≤ B_L(x) = Σ_{l=L+1}^{Nmax} m_l(anc_l(x))` with
//! `m_l(c) = max_a |d_l(corner_a(c))|` (the detail pyramid, computed only for cells that
//! contain surface vertices).

use super::{Body, BodyError};
use crate::geometry::lattice::{pack, trilinear_weights, unpack};

/// Per-body precomputation: the pyramid's extension weights, every surface vertex's
/// ancestor cells and local coordinates, and the cells that hold surface vertices.
#[derive(Debug, Clone)]
pub struct SurfaceLevels {
    pub(crate) nmax: u32,
    /// Per level `l < Nmax`: CSR rows over `V_{l+1}` giving `ũ_l` (one entry, weight 1,
    /// for an injection).
    pub(crate) pyramid_ptr: Vec<Vec<u32>>,
    pub(crate) pyramid_idx: Vec<Vec<u32>>,
    pub(crate) pyramid_w: Vec<Vec<f64>>,
    /// Ancestor cell of each surface vertex per level: `ancestors[l][v]`.
    pub(crate) ancestors: Vec<Vec<u32>>,
    /// Local coordinates in the fine cell (from the embedding weights) and the fine cell's
    /// lattice coordinates.
    pub(crate) local_fine: Vec<[f64; 3]>,
    pub(crate) fine_cell: Vec<[u32; 3]>,
    /// Position of each surface vertex's ancestor among the sorted distinct cells of level
    /// `l` that hold surface vertices: `anc_slot[l][v]`.
    pub(crate) anc_slot: Vec<Vec<u32>>,
    /// Sorted distinct corner vertices (indices into `V_l`) of the surface cells, and each
    /// surface cell's 8 corners as positions in that list.
    pub(crate) corner_vertices: Vec<Vec<u32>>,
    pub(crate) corner_slots: Vec<Vec<[u32; 8]>>,
    /// Per level `l < Nmax`, the sorted vertices of `V_l` whose pyramid value a camera
    /// surface needs (corners of surface cells, and the sources of those of level `l − 1`).
    pub(crate) needed: Vec<Vec<u32>>,
    /// Distinct fine nodes of the surface cells (the full surface's values read).
    pub(crate) fine_values: usize,
}

impl SurfaceLevels {
    pub fn new(body: &Body) -> Self {
        let nmax = body.max_level();
        let h = &body.hierarchy;
        let oct = &body.octree;
        let mut pyramid_ptr = Vec::new();
        let mut pyramid_idx = Vec::new();
        let mut pyramid_w = Vec::new();
        for l in 0..nmax {
            let lv = &h.levels[l as usize];
            let next = &h.levels[l as usize + 1];
            let step = 1u32 << (nmax - l); // level-l spacing in fine-lattice units
            let half = step / 2;
            let mut ptr = vec![0u32];
            let mut idx = Vec::new();
            let mut w = Vec::new();
            for &k in &lv.keys {
                if let Some(j) = next.find(k) {
                    idx.push(j as u32);
                    w.push(1.0);
                } else {
                    let v = unpack(k);
                    let fit = |pts: &[u32]| -> Option<Vec<f64>> {
                        let rows: Vec<[f64; 4]> = pts
                            .iter()
                            .map(|&j| {
                                let q = unpack(next.keys[j as usize]);
                                [1.0, (q[0] as f64 - v[0] as f64) / step as f64, (q[1] as f64 - v[1] as f64) / step as f64, (q[2] as f64 - v[2] as f64) / step as f64]
                            })
                            .collect();
                        let weights: Vec<f64> = rows.iter().map(|m| 1.0 / (1.0 + m[1] * m[1] + m[2] * m[2] + m[3] * m[3])).collect();
                        affine_fit_weights(&rows, &weights)
                    };
                    // First the V_{l+1} points next to v (the 3×3×3 block at level-(l+1)
                    // spacing: all lie in active level-l cells around v); when they do not
                    // span 3-D, every V_{l+1} point of the closed active level-l cells around v.
                    let mut pts: Vec<u32> = Vec::new();
                    for dz in -1i64..=1 {
                        for dy in -1i64..=1 {
                            for dx in -1i64..=1 {
                                let q = [v[0] as i64 + dx * half as i64, v[1] as i64 + dy * half as i64, v[2] as i64 + dz * half as i64];
                                if q.iter().any(|&x| x < 0 || x > u32::MAX as i64) {
                                    continue;
                                }
                                if let Some(j) = next.find(pack(q[0] as u32, q[1] as u32, q[2] as u32)) {
                                    pts.push(j as u32);
                                }
                            }
                        }
                    }
                    pts.sort_unstable();
                    let mut alpha = fit(&pts);
                    if alpha.is_none() {
                        pts.clear();
                        for a in 0..8u32 {
                            let o = [a & 1, (a >> 1) & 1, (a >> 2) & 1];
                            if (0..3).any(|c| v[c] < o[c] * step) {
                                continue;
                            }
                            let c = [v[0] / step - o[0], v[1] / step - o[1], v[2] / step - o[2]];
                            if oct.find(l, pack(c[0], c[1], c[2])).is_none() {
                                continue;
                            }
                            for dz in 0..3u32 {
                                for dy in 0..3u32 {
                                    for dx in 0..3u32 {
                                        let q = pack(c[0] * step + dx * half, c[1] * step + dy * half, c[2] * step + dz * half);
                                        if let Some(j) = next.find(q) {
                                            pts.push(j as u32);
                                        }
                                    }
                                }
                            }
                        }
                        pts.sort_unstable();
                        pts.dedup();
                        alpha = Some(fit(&pts).unwrap_or_else(|| vec![1.0 / pts.len() as f64; pts.len()]));
                    }
                    let alpha = alpha.expect("a fit or the mean");
                    for (j, a) in pts.iter().zip(alpha) {
                        idx.push(*j);
                        w.push(a);
                    }
                }
                ptr.push(idx.len() as u32);
            }
            pyramid_ptr.push(ptr);
            pyramid_idx.push(idx);
            pyramid_w.push(w);
        }
        let fine_keys = &oct.levels[nmax as usize].keys;
        let n = body.embedding.points.len();
        let mut local_fine = Vec::with_capacity(n);
        let mut fine_cell = Vec::with_capacity(n);
        let mut ancestors = vec![Vec::with_capacity(n); nmax as usize + 1];
        for e in &body.embedding.points {
            let w = e.weights;
            local_fine.push([w[1] + w[3] + w[5] + w[7], w[2] + w[3] + w[6] + w[7], w[4] + w[5] + w[6] + w[7]]);
            let c = unpack(fine_keys[e.cell as usize]);
            fine_cell.push(c);
            for l in 0..=nmax {
                let s = nmax - l;
                let i = if l == nmax { e.cell as usize } else { oct.find(l, pack(c[0] >> s, c[1] >> s, c[2] >> s)).expect("ancestor of an active cell is active") };
                ancestors[l as usize].push(i as u32);
            }
        }
        let surface_cells: Vec<Vec<u32>> = ancestors
            .iter()
            .map(|a| {
                let mut s = a.clone();
                s.sort_unstable();
                s.dedup();
                s
            })
            .collect();
        let anc_slot: Vec<Vec<u32>> = ancestors
            .iter()
            .zip(&surface_cells)
            .map(|(a, sc)| a.iter().map(|c| sc.binary_search(c).expect("ancestor is a surface cell") as u32).collect())
            .collect();
        let mut corner_vertices = Vec::with_capacity(nmax as usize + 1);
        let mut corner_slots = Vec::with_capacity(nmax as usize + 1);
        for (l, sc) in surface_cells.iter().enumerate() {
            let cc = &h.levels[l].cell_corners;
            let mut vs: Vec<u32> = sc.iter().flat_map(|&c| cc[c as usize]).collect();
            vs.sort_unstable();
            vs.dedup();
            let slots: Vec<[u32; 8]> = sc.iter().map(|&c| cc[c as usize].map(|v| vs.binary_search(&v).expect("corner listed") as u32)).collect();
            corner_vertices.push(vs);
            corner_slots.push(slots);
        }
        let fine_values = corner_vertices[nmax as usize].len();
        let mut needed: Vec<Vec<u32>> = Vec::with_capacity(nmax as usize);
        for l in 0..nmax as usize {
            let mut vs = corner_vertices[l].clone();
            if l > 0 {
                let prev: &Vec<u32> = &needed[l - 1];
                for &v in prev {
                    let (a, b) = (pyramid_ptr[l - 1][v as usize] as usize, pyramid_ptr[l - 1][v as usize + 1] as usize);
                    vs.extend_from_slice(&pyramid_idx[l - 1][a..b]);
                }
            }
            vs.sort_unstable();
            vs.dedup();
            needed.push(vs);
        }
        Self { nmax, pyramid_ptr, pyramid_idx, pyramid_w, ancestors, local_fine, fine_cell, anc_slot, corner_vertices, corner_slots, needed, fine_values }
    }

    /// Finest level.
    pub fn max_level(&self) -> u32 {
        self.nmax
    }

    pub(crate) fn check_u(&self, body: &Body, u: &[f64]) -> Result<(), BodyError> {
        let expected = 3 * body.node_count();
        if u.len() != expected {
            return Err(BodyError::Displacement { got: u.len(), expected });
        }
        Ok(())
    }

    /// The pyramid `ũ_l` for `l = 0..Nmax−1` (3 per vertex of `V_l`); level `Nmax` is `u`.
    pub fn pyramid(&self, u: &[f64]) -> Vec<Vec<f64>> {
        let nmax = self.nmax as usize;
        let mut out: Vec<Vec<f64>> = vec![Vec::new(); nmax];
        for l in (0..nmax).rev() {
            let ptr = &self.pyramid_ptr[l];
            let idx = &self.pyramid_idx[l];
            let w = &self.pyramid_w[l];
            let n = ptr.len() - 1;
            let mut cur = vec![0.0; 3 * n];
            {
                let next: &[f64] = if l + 1 == nmax { u } else { &out[l + 1] };
                for v in 0..n {
                    let mut s = [0.0; 3];
                    for e in ptr[v] as usize..ptr[v + 1] as usize {
                        let j = 3 * idx[e] as usize;
                        s[0] += w[e] * next[j];
                        s[1] += w[e] * next[j + 1];
                        s[2] += w[e] * next[j + 2];
                    }
                    cur[3 * v..3 * v + 3].copy_from_slice(&s);
                }
            }
            out[l] = cur;
        }
        out
    }

    /// The pyramid restricted to what a camera surface reads (other entries stay 0);
    /// returns also the number of values computed.
    pub fn pyramid_for_surface(&self, u: &[f64]) -> (Vec<Vec<f64>>, usize) {
        let nmax = self.nmax as usize;
        let mut out: Vec<Vec<f64>> = vec![Vec::new(); nmax];
        let mut computed = 0;
        for l in (0..nmax).rev() {
            let ptr = &self.pyramid_ptr[l];
            let idx = &self.pyramid_idx[l];
            let w = &self.pyramid_w[l];
            let mut cur = vec![0.0; 3 * (ptr.len() - 1)];
            {
                let next: &[f64] = if l + 1 == nmax { u } else { &out[l + 1] };
                for &v in &self.needed[l] {
                    let v = v as usize;
                    let mut s = [0.0; 3];
                    for e in ptr[v] as usize..ptr[v + 1] as usize {
                        let j = 3 * idx[e] as usize;
                        s[0] += w[e] * next[j];
                        s[1] += w[e] * next[j + 1];
                        s[2] += w[e] * next[j + 2];
                    }
                    cur[3 * v..3 * v + 3].copy_from_slice(&s);
                }
            }
            computed += self.needed[l].len();
            out[l] = cur;
        }
        (out, computed)
    }

    /// Level-`l` values: the pyramid's, or `u` at `Nmax`.
    pub(crate) fn values<'a>(&self, pyr: &'a [Vec<f64>], u: &'a [f64], l: u32) -> &'a [f64] {
        if l == self.nmax {
            u
        } else {
            &pyr[l as usize]
        }
    }

    /// Deformed position of surface vertex `i` from the level-`l` field (accumulated onto
    /// the rest position in the order `Simulation::deformed_surface` uses).
    pub(crate) fn position_at(&self, body: &Body, vals: &[f64], i: usize, l: u32) -> [f64; 3] {
        let cell = self.ancestors[l as usize][i] as usize;
        let corners = &body.hierarchy.levels[l as usize].cell_corners[cell];
        let w = if l == self.nmax {
            body.embedding.points[i].weights
        } else {
            let s = self.nmax - l;
            let scale = 1.0 / (1u64 << s) as f64;
            let fc = self.fine_cell[i];
            let mask = (1u32 << s) - 1;
            let t = std::array::from_fn(|c| ((fc[c] & mask) as f64 + self.local_fine[i][c]) * scale);
            trilinear_weights(t)
        };
        let mut p = body.surface.vertices[i];
        for a in 0..8 {
            let j = 3 * corners[a] as usize;
            for c in 0..3 {
                p[c] += w[a] * vals[j + c];
            }
        }
        p
    }

    /// The whole surface from the field truncated at one level (`level = Nmax`: the full
    /// surface, identical to `Simulation::deformed_surface`).
    pub fn surface_at_level(&self, body: &Body, u: &[f64], level: u32) -> Result<Vec<[f64; 3]>, BodyError> {
        self.check_u(body, u)?;
        if level > self.nmax {
            return Err(BodyError::SurfaceLevel { level, max: self.nmax });
        }
        let pyr = self.pyramid(u);
        let vals = self.values(&pyr, u, level);
        Ok((0..self.local_fine.len()).map(|i| self.position_at(body, vals, i, level)).collect())
    }

    /// Per-vertex error bounds `B_L` for `L = 0..=Nmax` (row-major `[vertex][level]`),
    /// from the detail pyramid of the surface cells; returns also the details evaluated.
    pub fn error_bounds(&self, body: &Body, u: &[f64], pyr: &[Vec<f64>]) -> (Vec<f64>, usize) {
        let nmax = self.nmax as usize;
        let h = &body.hierarchy;
        // m_l(c) for the surface cells of each level l >= 1 (in surface-cell order).
        let mut m: Vec<Vec<f64>> = vec![Vec::new(); nmax + 1];
        let mut details = 0usize;
        for l in 1..=nmax {
            let lv = &h.levels[l];
            let cur = self.values(pyr, u, l as u32);
            let prev = &pyr[l - 1];
            let dv: Vec<f64> = self.corner_vertices[l]
                .iter()
                .map(|&v| {
                    let v = v as usize;
                    let mut s = [cur[3 * v], cur[3 * v + 1], cur[3 * v + 2]];
                    for e in lv.parent_ptr[v] as usize..lv.parent_ptr[v + 1] as usize {
                        let p = 3 * lv.parent_idx[e] as usize;
                        let w = lv.parent_w[e];
                        s[0] -= w * prev[p];
                        s[1] -= w * prev[p + 1];
                        s[2] -= w * prev[p + 2];
                    }
                    norm(s)
                })
                .collect();
            details += dv.len();
            m[l] = self.corner_slots[l].iter().map(|sl| sl.iter().fold(0.0f64, |mx, &k| mx.max(dv[k as usize]))).collect();
        }
        let n = self.local_fine.len();
        let mut bounds = vec![0.0; n * (nmax + 1)];
        for i in 0..n {
            let b = &mut bounds[i * (nmax + 1)..(i + 1) * (nmax + 1)];
            for l in (1..=nmax).rev() {
                b[l - 1] = b[l] + m[l][self.anc_slot[l][i] as usize];
            }
        }
        (bounds, details)
    }
}

/// Weights `α_j = w_j m_jᵀ N⁻¹ e₀` of the weighted least-squares affine fit evaluated at
/// the origin (`m_j = [1, dx, dy, dz]`); `None` when the points do not span 3-D.
fn affine_fit_weights(rows: &[[f64; 4]], w: &[f64]) -> Option<Vec<f64>> {
    if rows.len() < 4 {
        return None;
    }
    let mut nm = [[0.0f64; 4]; 4];
    for (m, &wj) in rows.iter().zip(w) {
        for r in 0..4 {
            for c in 0..4 {
                nm[r][c] += wj * m[r] * m[c];
            }
        }
    }
    // Solve N y = e0 by Gaussian elimination with partial pivoting.
    let mut a = nm;
    let mut y = [1.0, 0.0, 0.0, 0.0];
    for k in 0..4 {
        let p = (k..4).max_by(|&i, &j| a[i][k].abs().partial_cmp(&a[j][k].abs()).unwrap_or(std::cmp::Ordering::Equal)).unwrap_or(k);
        if a[p][k].abs() < 1e-10 * nm[0][0].max(1e-300) {
            return None;
        }
        a.swap(k, p);
        y.swap(k, p);
        for i in k + 1..4 {
            let f = a[i][k] / a[k][k];
            let pivot_row = a[k];
            for (aij, akj) in a[i].iter_mut().zip(pivot_row).skip(k) {
                *aij -= f * akj;
            }
            y[i] -= f * y[k];
        }
    }
    for k in (0..4).rev() {
        let mut s = y[k];
        for j in k + 1..4 {
            s -= a[k][j] * y[j];
        }
        y[k] = s / a[k][k];
    }
    Some(rows.iter().zip(w).map(|(m, &wj)| wj * (y[0] * m[0] + y[1] * m[1] + y[2] * m[2] + y[3] * m[3])).collect())
}

fn norm(a: [f64; 3]) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}
