//! The rendering level `N_Rend`: the surface evaluated from the displacement field
//! truncated at a level, chosen per surface vertex from a camera.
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
//! contain surface vertices). A world error `e` at camera depth `z` moves the projection
//! by at most `f |e| κ / (z − |e|)` pixels (`f` the focal length in pixels,
//! `κ = √(1 + tan²(fov_x/2) + tan²(fov_y/2))` the frustum's widest ray), so a visible
//! vertex takes the coarsest `L` whose bound projects below the pixel tolerance.
//!
//! **Visibility.** The surface is first evaluated at a *probe* level (default `Nmax − 1`)
//! with its bound `B_probe`. A vertex is hidden when it lies outside the view
//! frustum widened by `B_probe` and a pixel margin, or when every triangle around it faces
//! away from the camera on the *full-level* surface (`n̂ · t̂ > backface_cos`, `t̂` the unit
//! ray from the eye to the triangle's centroid). The probe decides a triangle's facing when
//! its margin (from `B_probe` and the edge lengths) allows; otherwise the triangle's
//! vertices are evaluated at `Nmax` and tested exactly, so the classification is the full
//! surface's, not an estimate. Vertices whose required level is at most `hidden_level`
//! (small on screen) skip the facing test. Hidden vertices take `hidden_level`. No occlusion test (depth buffer) is made:
//! front-facing vertices hidden behind another part of the body stay at the visible level.

use super::lattice::{pack, unpack};
use crate::body::Body;
use crate::geometry::lattice::trilinear_weights;
use std::time::Instant;
use thiserror::Error;

/// Errors of the rendering-level module.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum RenderError {
    #[error("invalid camera: {0}")]
    Camera(String),
    #[error("the displacement has {got} values, expected {expected} (3 per fine node)")]
    Displacement { got: usize, expected: usize },
    #[error("level {level} is out of range: use 0..={max}")]
    Level { level: u32, max: u32 },
    #[error("invalid rendering parameter: {0}")]
    Params(String),
}

/// A pinhole camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Eye position (m).
    pub position: [f64; 3],
    /// View direction (any length > 0).
    pub forward: [f64; 3],
    /// Approximate up direction (made orthogonal to `forward`); default `+z`.
    pub up: [f64; 3],
    /// Vertical field of view in degrees, in (0, 180).
    pub fov_y_degrees: f64,
    /// Image height in pixels (> 0).
    pub height_px: f64,
    /// Image width in pixels (> 0); default equal to the height.
    pub width_px: f64,
}

impl Camera {
    /// A camera at `position` looking at `target`, square image.
    pub fn look_at(position: [f64; 3], target: [f64; 3], fov_y_degrees: f64, height_px: f64) -> Self {
        Self { position, forward: sub(target, position), up: [0.0, 0.0, 1.0], fov_y_degrees, height_px, width_px: height_px }
    }

    /// Orthonormal frame and projection constants; validates every field.
    pub fn frame(&self) -> Result<CameraFrame, RenderError> {
        let finite = |v: &[f64; 3]| v.iter().all(|x| x.is_finite());
        if !finite(&self.position) || !finite(&self.forward) || !finite(&self.up) {
            return Err(RenderError::Camera(format!(
                "position, forward and up must be finite, got position {:?}, forward {:?}, up {:?}",
                self.position, self.forward, self.up
            )));
        }
        if !(self.fov_y_degrees > 0.0 && self.fov_y_degrees < 180.0) {
            return Err(RenderError::Camera(format!("the vertical field of view must be in (0, 180) degrees, got {}", self.fov_y_degrees)));
        }
        if !(self.height_px > 0.0 && self.height_px.is_finite() && self.width_px > 0.0 && self.width_px.is_finite()) {
            return Err(RenderError::Camera(format!("image height and width must be > 0 pixels, got {} x {}", self.width_px, self.height_px)));
        }
        let fl = norm(self.forward);
        if fl.is_nan() || fl <= 0.0 {
            return Err(RenderError::Camera("the view direction is zero: give a forward vector or a look-at point away from the position".into()));
        }
        let f = scale(self.forward, 1.0 / fl);
        let mut up = self.up;
        if norm(cross(f, up)) < 1e-6 * norm(up).max(1e-300) {
            // Up parallel to the view (or zero): any perpendicular direction will do.
            up = if f[2].abs() < 0.9 { [0.0, 0.0, 1.0] } else { [0.0, 1.0, 0.0] };
        }
        let r = cross(f, up);
        let r = scale(r, 1.0 / norm(r));
        let u = cross(r, f);
        let tan_y = (0.5 * self.fov_y_degrees.to_radians()).tan();
        let focal = 0.5 * self.height_px / tan_y;
        let tan_x = 0.5 * self.width_px / focal;
        Ok(CameraFrame {
            eye: self.position,
            right: r,
            up: u,
            forward: f,
            focal_px: focal,
            half_width_px: 0.5 * self.width_px,
            half_height_px: 0.5 * self.height_px,
            kappa: (1.0 + tan_x * tan_x + tan_y * tan_y).sqrt(),
        })
    }
}

/// A validated camera: orthonormal axes and projection constants.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraFrame {
    pub eye: [f64; 3],
    pub right: [f64; 3],
    pub up: [f64; 3],
    pub forward: [f64; 3],
    /// Focal length in pixels, `(H/2) / tan(fov_y/2)`.
    pub focal_px: f64,
    pub half_width_px: f64,
    pub half_height_px: f64,
    /// `√(1 + tan²(fov_x/2) + tan²(fov_y/2))`: the pixel-error factor at the frustum corner.
    pub kappa: f64,
}

impl CameraFrame {
    /// Camera coordinates `(x right, y up, z depth)`.
    pub fn to_camera(&self, p: [f64; 3]) -> [f64; 3] {
        let d = sub(p, self.eye);
        [dot(d, self.right), dot(d, self.up), dot(d, self.forward)]
    }
    /// Pixel coordinates (x right, y down from the top-left corner) of a point in front.
    pub fn project(&self, p: [f64; 3]) -> [f64; 2] {
        let c = self.to_camera(p);
        [self.half_width_px + self.focal_px * c[0] / c[2], self.half_height_px - self.focal_px * c[1] / c[2]]
    }
    /// Largest on-screen shift (pixels) of a point at depth ≥ `z` moved by at most `e` (m);
    /// infinite when the moved point may reach the eye plane.
    pub fn pixel_bound(&self, e: f64, z: f64) -> f64 {
        if e == 0.0 {
            return 0.0;
        }
        let zmin = z - e;
        if zmin <= 0.0 {
            f64::INFINITY
        } else {
            self.focal_px * self.kappa * e / zmin
        }
    }
}

/// Parameters of the per-vertex level choice.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderParams {
    /// Largest on-screen difference from the full-level surface on a visible vertex
    /// (pixels). Default 0.5.
    pub tolerance_px: f64,
    /// Level of hidden vertices (off-screen or back-facing), clamped to `Nmax`. Default 1.
    pub hidden_level: u32,
    /// Level of the visibility pass; `None` = `Nmax − 1` (at least 0). A coarser probe
    /// reads fewer coefficients but its margins leave more triangles undecided (evaluated
    /// at `Nmax`); on the liver `Nmax − 1` costs least in total (`Nmax`: every test exact).
    pub probe_level: Option<u32>,
    /// A triangle of the full-level surface faces away when `n̂ · t̂ > backface_cos` (`t̂`
    /// the unit ray from the eye to its centroid), in [0, 1). Default 0 (geometric
    /// back-facing); larger keeps more grazing triangles visible.
    pub backface_cos: f64,
    /// Extra margin of the frustum test, in pixels (beyond the probe bound). Default 2.
    pub frustum_margin_px: f64,
}

impl Default for RenderParams {
    fn default() -> Self {
        Self { tolerance_px: 0.5, hidden_level: 1, probe_level: None, backface_cos: 0.0, frustum_margin_px: 2.0 }
    }
}

/// Work and time of one camera surface, beside what the full-level surface costs.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RenderStats {
    /// Surface vertices.
    pub vertices: usize,
    /// Vertices classified visible (in the frustum and front-facing at the probe level).
    pub visible: usize,
    /// Vertices evaluated at `Nmax`.
    pub at_full_level: usize,
    /// Vertices per level `0..=Nmax`.
    pub per_level: Vec<usize>,
    /// Hierarchical coefficient reads of the evaluation: a vertex at level `L` sums 8
    /// coefficients per level `0..=L`; the full surface reads `8 (Nmax + 1)` per vertex.
    pub coefficient_reads: u64,
    pub coefficient_reads_full: u64,
    /// Coefficient reads of the visibility pass (the probe surface, and the exact facing
    /// evaluations at `Nmax`), counted the same way.
    pub visibility_reads: u64,
    /// Distinct vertex values the evaluation reads (what a GPU skinning pass would upload):
    /// distinct `(level, vertex)` pairs against distinct fine nodes of the surface cells.
    pub values_read: usize,
    pub values_read_full: usize,
    /// Vertex values computed by the pyramid (coarse levels) and details evaluated.
    pub pyramid_values: usize,
    pub detail_values: usize,
    /// Vertices evaluated at `Nmax` for the exact facing test of undecided triangles.
    pub exact_facing_evaluations: usize,
    /// Displayed vertices taken from the visibility pass (probe or exact) unchanged.
    pub reused_positions: usize,
    /// Seconds: pyramid and details, probe and visibility, level choice and evaluation.
    pub pyramid_seconds: f64,
    pub visibility_seconds: f64,
    pub evaluation_seconds: f64,
    pub total_seconds: f64,
}

impl RenderStats {
    /// `1 − reads / reads_full` (hierarchical coefficient reads saved).
    pub fn work_saved(&self) -> f64 {
        if self.coefficient_reads_full == 0 {
            0.0
        } else {
            1.0 - self.coefficient_reads as f64 / self.coefficient_reads_full as f64
        }
    }
    /// The same, counting the visibility pass as spent work.
    pub fn work_saved_with_visibility(&self) -> f64 {
        if self.coefficient_reads_full == 0 {
            0.0
        } else {
            1.0 - (self.coefficient_reads + self.visibility_reads) as f64 / self.coefficient_reads_full as f64
        }
    }
}

/// A surface evaluated for a camera.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraSurface {
    /// Deformed vertex positions (m).
    pub positions: Vec<[f64; 3]>,
    /// Level each vertex was evaluated at.
    pub levels: Vec<u8>,
    /// Visibility classification (frustum and front-facing at the probe level).
    pub visible: Vec<bool>,
    /// Error bound of each vertex's position against the full-level surface (m).
    pub bound: Vec<f64>,
    pub stats: RenderStats,
}

/// Per-body precomputation: the pyramid's extension weights, every surface vertex's
/// ancestor cells and local coordinates, and the cells that hold surface vertices.
#[derive(Debug, Clone)]
pub struct SurfaceLevels {
    nmax: u32,
    /// Per level `l < Nmax`: CSR rows over `V_{l+1}` giving `ũ_l` (one entry, weight 1,
    /// for an injection).
    pyramid_ptr: Vec<Vec<u32>>,
    pyramid_idx: Vec<Vec<u32>>,
    pyramid_w: Vec<Vec<f64>>,
    /// Ancestor cell of each surface vertex per level: `ancestors[l][v]`.
    ancestors: Vec<Vec<u32>>,
    /// Local coordinates in the fine cell (from the embedding weights) and the fine cell's
    /// lattice coordinates.
    local_fine: Vec<[f64; 3]>,
    fine_cell: Vec<[u32; 3]>,
    /// Position of each surface vertex's ancestor among the sorted distinct cells of level
    /// `l` that hold surface vertices: `anc_slot[l][v]`.
    anc_slot: Vec<Vec<u32>>,
    /// Sorted distinct corner vertices (indices into `V_l`) of the surface cells, and each
    /// surface cell's 8 corners as positions in that list.
    corner_vertices: Vec<Vec<u32>>,
    corner_slots: Vec<Vec<[u32; 8]>>,
    /// Per level `l < Nmax`, the sorted vertices of `V_l` whose pyramid value a camera
    /// surface needs (corners of surface cells, and the sources of those of level `l − 1`).
    needed: Vec<Vec<u32>>,
    /// Distinct fine nodes of the surface cells (the full surface's values read).
    fine_values: usize,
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

    fn check_u(&self, body: &Body, u: &[f64]) -> Result<(), RenderError> {
        let expected = 3 * body.node_count();
        if u.len() != expected {
            return Err(RenderError::Displacement { got: u.len(), expected });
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
    fn values<'a>(&self, pyr: &'a [Vec<f64>], u: &'a [f64], l: u32) -> &'a [f64] {
        if l == self.nmax {
            u
        } else {
            &pyr[l as usize]
        }
    }

    /// Deformed position of surface vertex `i` from the level-`l` field (accumulated onto
    /// the rest position in the order `Simulation::deformed_surface` uses).
    fn position_at(&self, body: &Body, vals: &[f64], i: usize, l: u32) -> [f64; 3] {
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
    pub fn surface_at_level(&self, body: &Body, u: &[f64], level: u32) -> Result<Vec<[f64; 3]>, RenderError> {
        self.check_u(body, u)?;
        if level > self.nmax {
            return Err(RenderError::Level { level, max: self.nmax });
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

    /// The surface for a camera: hidden vertices at `hidden_level`, visible ones at the
    /// coarsest level whose error bound projects below `tolerance_px`.
    pub fn surface_for_camera(&self, body: &Body, u: &[f64], camera: &Camera, params: &RenderParams) -> Result<CameraSurface, RenderError> {
        let t0 = Instant::now();
        self.check_u(body, u)?;
        let frame = camera.frame()?;
        if !(params.tolerance_px > 0.0 && params.tolerance_px.is_finite()) {
            return Err(RenderError::Params(format!("tolerance_px must be finite and > 0, got {}", params.tolerance_px)));
        }
        if !(params.backface_cos.is_finite() && params.backface_cos >= 0.0 && params.backface_cos < 1.0) {
            return Err(RenderError::Params(format!("backface_cos must be in [0, 1), got {}", params.backface_cos)));
        }
        if !(params.frustum_margin_px.is_finite() && params.frustum_margin_px >= 0.0) {
            return Err(RenderError::Params(format!("frustum_margin_px must be finite and >= 0, got {}", params.frustum_margin_px)));
        }
        let nmax = self.nmax;
        let probe = params.probe_level.unwrap_or(nmax.saturating_sub(1));
        if probe > nmax {
            return Err(RenderError::Level { level: probe, max: nmax });
        }
        let hidden = params.hidden_level.min(nmax);
        let n = self.local_fine.len();
        let np1 = nmax as usize + 1;

        let (pyr, pyramid_values) = self.pyramid_for_surface(u);
        let (bounds, detail_values) = self.error_bounds(body, u, &pyr);
        let t1 = Instant::now();

        // 1. Probe surface; per vertex the frustum test (widened by the probe bound) and the
        //    level a visible vertex would need (from the depth lower bound).
        let pvals = self.values(&pyr, u, probe);
        let probe_pos: Vec<[f64; 3]> = (0..n).map(|i| self.position_at(body, pvals, i, probe)).collect();
        let mut in_frustum = vec![false; n];
        let mut need = vec![0u32; n];
        for i in 0..n {
            let b = &bounds[i * np1..(i + 1) * np1];
            let bc = b[probe as usize];
            let c = frame.to_camera(probe_pos[i]);
            in_frustum[i] = if c[2] + bc <= 0.0 {
                false // behind the eye even with the bound
            } else if c[2] - bc <= 0.0 {
                true // may reach the eye plane: keep it
            } else {
                let margin = params.frustum_margin_px + frame.pixel_bound(bc, c[2]);
                let px = frame.focal_px * c[0] / c[2];
                let py = frame.focal_px * c[1] / c[2];
                px.abs() <= frame.half_width_px + margin && py.abs() <= frame.half_height_px + margin
            };
            let z = c[2] - bc; // lower bound of the full-level depth
            need[i] = (0..=nmax).find(|&l| frame.pixel_bound(b[l as usize], z) <= params.tolerance_px).unwrap_or(nmax);
        }
        // 2. Facing, only where it matters (a vertex in the frustum needing more than
        //    `hidden_level`). s = n · (centroid − eye) > c |n| |r| means facing away
        //    (c = backface_cos). Every full-level vertex is within B (the probe bound) of its
        //    probe position, so |Δn| ≤ 2B(|e1| + |e2|) + 4B², |Δs| ≤ |Δn||r| + (|n| + |Δn|)B:
        //    a triangle is surely front- or back-facing when the margin decides; otherwise
        //    (near the silhouette, or small against B) its vertices are evaluated at Nmax and
        //    tested exactly. With the probe at Nmax every test is exact.
        let c = params.backface_cos;
        let mut facing = vec![false; n];
        let mut exact: Vec<Option<[f64; 3]>> = vec![None; n];
        let mut exact_evaluations = 0usize;
        let facing_away = |p: [[f64; 3]; 3], slack: Option<f64>| -> Option<bool> {
            let nrm = cross(sub(p[1], p[0]), sub(p[2], p[0]));
            let centroid = [(p[0][0] + p[1][0] + p[2][0]) / 3.0, (p[0][1] + p[1][1] + p[2][1]) / 3.0, (p[0][2] + p[1][2] + p[2][2]) / 3.0];
            let ray = sub(centroid, frame.eye);
            let (ln, lr) = (norm(nrm), norm(ray));
            let sv = dot(nrm, ray);
            match slack {
                None => Some(ln > 0.0 && lr > 0.0 && sv > c * ln * lr),
                Some(b) => {
                    let dn = 2.0 * b * (norm(sub(p[1], p[0])) + norm(sub(p[2], p[0]))) + 4.0 * b * b;
                    let ds = dn * lr + (ln + dn) * b;
                    if sv - ds > c * (ln + dn) * (lr + b) {
                        Some(true)
                    } else if sv + ds <= c * (ln - dn).max(0.0) * (lr - b).max(0.0) {
                        Some(false)
                    } else {
                        None
                    }
                }
            }
        };
        let matters = |i: usize| in_frustum[i] && need[i] > hidden;
        for t in &body.surface.triangles {
            let ids = [t[0] as usize, t[1] as usize, t[2] as usize];
            if !ids.iter().any(|&i| matters(i)) {
                continue;
            }
            let b = if probe == nmax { 0.0 } else { ids.iter().map(|&i| bounds[i * np1 + probe as usize]).fold(0.0, f64::max) };
            let decided = if probe == nmax { facing_away(ids.map(|i| probe_pos[i]), None) } else { facing_away(ids.map(|i| probe_pos[i]), Some(b)) };
            let away = match decided {
                Some(a) => a,
                None => {
                    let full = ids.map(|i| {
                        *exact[i].get_or_insert_with(|| {
                            exact_evaluations += 1;
                            self.position_at(body, u, i, nmax)
                        })
                    });
                    facing_away(full, None).unwrap_or(false)
                }
            };
            if !away {
                for &v in &ids {
                    facing[v] = true;
                }
            }
        }
        // A vertex is visible when in the frustum and, if it needs more than hidden_level,
        // on a camera-facing triangle (coarse-enough vertices need no facing test).
        let visible: Vec<bool> = (0..n).map(|i| in_frustum[i] && (need[i] <= hidden || facing[i])).collect();
        let t2 = Instant::now();

        // 3. Level choice and evaluation (positions already evaluated at Nmax are reused).
        let mut levels = vec![0u8; n];
        let mut bound = vec![0.0; n];
        for i in 0..n {
            let l = if visible[i] { need[i] } else { hidden };
            levels[i] = l as u8;
            bound[i] = bounds[i * np1 + l as usize];
        }
        let mut per_level = vec![0usize; np1];
        let mut marks: Vec<Vec<bool>> = body.hierarchy.levels.iter().map(|lv| vec![false; lv.keys.len()]).collect();
        let mut values_read = 0usize;
        let mut positions = Vec::with_capacity(n);
        let mut reused = 0usize;
        for i in 0..n {
            let l = levels[i] as u32;
            per_level[l as usize] += 1;
            for &v in &body.hierarchy.levels[l as usize].cell_corners[self.ancestors[l as usize][i] as usize] {
                let mk = &mut marks[l as usize][v as usize];
                if !*mk {
                    *mk = true;
                    values_read += 1;
                }
            }
            let reuse = if l == nmax { exact[i].or(if probe == nmax { Some(probe_pos[i]) } else { None }) } else if l == probe { Some(probe_pos[i]) } else { None };
            positions.push(match reuse {
                Some(p) => {
                    reused += 1;
                    p
                }
                None => self.position_at(body, self.values(&pyr, u, l), i, l),
            });
        }
        let t3 = Instant::now();
        let coefficient_reads: u64 = levels.iter().map(|&l| 8 * (l as u64 + 1)).sum();
        let stats = RenderStats {
            vertices: n,
            visible: visible.iter().filter(|&&v| v).count(),
            at_full_level: per_level[nmax as usize],
            per_level,
            coefficient_reads,
            coefficient_reads_full: 8 * (nmax as u64 + 1) * n as u64,
            // The probe and exact evaluations, less what the displayed surface reused.
            visibility_reads: (8 * (probe as u64 + 1) * n as u64 + 8 * (nmax as u64 + 1) * exact_evaluations as u64)
                .saturating_sub(levels.iter().zip(0..n).filter(|(&l, i)| (l as u32 == nmax && exact[*i].is_some()) || l as u32 == probe).map(|(&l, _)| 8 * (l as u64 + 1)).sum::<u64>()),
            reused_positions: reused,
            values_read,
            values_read_full: self.fine_values,
            pyramid_values,
            detail_values,
            exact_facing_evaluations: exact_evaluations,
            pyramid_seconds: (t1 - t0).as_secs_f64(),
            visibility_seconds: (t2 - t1).as_secs_f64(),
            evaluation_seconds: (t3 - t2).as_secs_f64(),
            total_seconds: (t3 - t0).as_secs_f64(),
        };
        Ok(CameraSurface { positions, levels, visible, bound, stats })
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

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}
fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}
fn scale(a: [f64; 3], s: f64) -> [f64; 3] {
    [a[0] * s, a[1] * s, a[2] * s]
}
