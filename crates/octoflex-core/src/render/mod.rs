//! The rendering level `N_Rend`: the surface evaluated from the displacement field
//! truncated at a level, chosen per surface vertex from a camera.
//!
//! The level-`L` field `ũ_L` and its error bound `B_L` are the body's
//! ([`crate::body::SurfaceLevels`]). A world error `e` at camera depth `e` at camera depth `z` moves the projection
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

mod camera;
mod view;

use crate::body::BodyError;
use thiserror::Error;

/// Errors of the rendering-level module.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum RenderError {
    #[error("invalid camera: {0}")]
    Camera(String),
    #[error(transparent)]
    Body(#[from] BodyError),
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
