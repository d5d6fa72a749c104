//! The surface of a [`StateView`] for a camera.

use super::{Camera, CameraSurface, RenderError, RenderParams};
use crate::simulation::StateView;
use std::time::Instant;

impl StateView {
    /// The surface for a camera, and the seconds spent building the per-body
    /// precomputation in this call (0 once it is built).
    pub fn surface_for_camera(&self, camera: &Camera, params: &RenderParams) -> Result<(CameraSurface, f64), RenderError> {
        let t0 = Instant::now();
        let ready = self.surface_levels_ready();
        let levels = self.surface_levels();
        let setup = if ready { 0.0 } else { t0.elapsed().as_secs_f64() };
        Ok((levels.surface_for_camera(self.body(), &self.fine_displacement(), camera, params)?, setup))
    }
}
