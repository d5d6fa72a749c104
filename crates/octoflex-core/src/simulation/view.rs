//! [`StateView`]: a completed state of a [`Simulation`], detached from it.
//!
//! A view holds copies of `u`, `v` and `t` (and the deformed surface evaluated from them)
//! with the discretization they live on (shared, not copied),
//! so a reader on another thread (a render loop, a probe, a logger) gets a consistent
//! state while the simulation goes on stepping: the view of step `k` stays what it is
//! whatever step `k + 1` does. The surfaces at coarser levels (and, in `crate::render`,
//! the surface for a camera) are evaluated from the view's `u` with the per-body
//! [`SurfaceLevels`] the simulation owns (built once, at the first call on the simulation
//! or any of its views).

use super::error::SimulationError;
use super::simulation::Simulation;
use crate::discretization::Discretization;
use crate::body::embedding::embed_point;
use crate::body::{Body, BodyError, SurfaceLevels};
use std::sync::{Arc, OnceLock};

/// A snapshot of a simulation's state after a completed step or change.
#[derive(Debug, Clone)]
pub struct StateView {
    body: Arc<Body>,
    disc: Discretization,
    levels: Arc<OnceLock<SurfaceLevels>>,
    u: Vec<f64>,
    v: Vec<f64>,
    time: f64,
    surface: Vec<[f64; 3]>,
    energies: Option<[f64; 4]>,
}

impl Simulation {
    /// A view of the current state; with `energies`, [`Simulation::energies`] evaluated
    /// for it too (an operator application and, with a nonlinear law, an evaluation of
    /// every cell: ask only when they will be read).
    pub fn view(&self, energies: bool) -> StateView {
        StateView {
            body: self.body.clone(),
            disc: self.disc.clone(),
            levels: self.surface_levels.clone(),
            u: self.u.clone(),
            v: self.v.clone(),
            time: self.time,
            surface: self.deformed_surface(),
            energies: energies.then(|| self.energies()),
        }
    }

    /// Makes `view` a view of the current state, reusing its buffers (a double-buffered
    /// publisher refreshes the view no reader holds any more instead of allocating one).
    pub fn refresh_view(&self, view: &mut StateView, energies: bool) {
        if !Arc::ptr_eq(&view.body, &self.body) {
            *view = self.view(energies);
            return;
        }
        view.levels = self.surface_levels.clone();
        view.disc = self.disc.clone();
        view.u.clone_from(&self.u);
        view.v.clone_from(&self.v);
        view.time = self.time;
        self.deformed_surface_into(&mut view.surface);
        view.energies = energies.then(|| self.energies());
    }

    /// The rendering level's per-body precomputation, built at the first call.
    pub fn surface_levels(&self) -> &SurfaceLevels {
        self.surface_levels.get_or_init(|| SurfaceLevels::new(&self.body))
    }
}

impl StateView {
    pub fn body(&self) -> &Arc<Body> {
        &self.body
    }

    /// Nodal displacements (`3 n`).
    pub fn displacement(&self) -> &[f64] {
        &self.u
    }

    /// Nodal velocities (`3 n`).
    pub fn velocity(&self) -> &[f64] {
        &self.v
    }

    /// Simulated time (s).
    pub fn time(&self) -> f64 {
        self.time
    }

    /// Number of nodal DOFs (`3 n`).
    pub fn dofs(&self) -> usize {
        self.u.len()
    }

    /// The deformed surface vertices, bit for bit [`Simulation::deformed_surface`] of the
    /// state viewed.
    pub fn deformed_surface(&self) -> &[[f64; 3]] {
        &self.surface
    }

    /// Kinetic, elastic, spring and gravity energies (J), if the view was taken with them.
    pub fn energies(&self) -> Option<[f64; 4]> {
        self.energies
    }

    /// Displacement at points (m), as [`Simulation::probe`].
    pub fn probe(&self, points: &[[f64; 3]]) -> Result<Vec<[f64; 3]>, SimulationError> {
        points
            .iter()
            .map(|&p| {
                super::simulation::check_finite("point", &p)?;
                let e = embed_point(&self.body, p);
                let limit = 2.0 * self.body.cell_size(self.body.max_level());
                if e.distance > limit {
                    return Err(SimulationError::OutsideBody { point: p, distance: e.distance, limit });
                }
                Ok(super::loads::Anchor::of(&e).tie(&self.disc).eval(&self.u))
            })
            .collect()
    }

    /// Whether the rendering level's precomputation is built (a surface for a camera then
    /// costs no set-up).
    pub fn surface_levels_ready(&self) -> bool {
        self.levels.get().is_some()
    }

    /// The per-body precomputation shared with the simulation, built at the first call.
    pub fn surface_levels(&self) -> &SurfaceLevels {
        self.levels.get_or_init(|| SurfaceLevels::new(&self.body))
    }

    /// The displacement on the fine nodes (`3 n`): the view's own on uniform leaves, the
    /// leaves' field prolonged on adaptive ones.
    pub fn fine_displacement(&self) -> std::borrow::Cow<'_, [f64]> {
        self.disc.fine_field(&self.u)
    }

    /// The surface from the displacement truncated at `level` (`Nmax`: the deformed surface).
    pub fn surface_at_level(&self, level: u32) -> Result<Vec<[f64; 3]>, BodyError> {
        self.surface_levels().surface_at_level(&self.body, &self.fine_displacement(), level)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fem::Material;
    use crate::render::{Camera, RenderParams};
    use crate::body::{BodyParams, FillSource};

    fn beam() -> Simulation {
        let params = BodyParams { max_level: 2, ..Default::default() };
        let body = Body::new(FillSource::Box { lo: [0.0; 3], hi: [1.0, 0.25, 0.25] }, &params).unwrap();
        let mut sim = Simulation::new(Arc::new(body), Material::default()).unwrap();
        sim.fix_box([-1.0; 3], [0.01, 1.0, 1.0], [true; 3], [0.0; 3], false).unwrap();
        sim.set_gravity([0.0, 0.0, -9.81]).unwrap();
        sim
    }

    /// A view keeps the state it was taken at, bit for bit, while the simulation steps on.
    #[test]
    fn a_view_is_the_state_it_was_taken_at() {
        let mut sim = beam();
        sim.step(0.01).unwrap();
        let view = sim.view(true);
        let (surface, u, energies) = (sim.deformed_surface(), sim.displacement().to_vec(), sim.energies());
        sim.step(0.01).unwrap();
        assert_ne!(sim.deformed_surface(), surface);
        assert_eq!(view.deformed_surface(), &surface[..]);
        assert_eq!(view.displacement(), &u[..]);
        assert_eq!(view.energies(), Some(energies));
        assert_eq!(view.time(), 0.01);
        let tip = [[1.0, 0.125, 0.125]];
        let p = view.probe(&tip).unwrap();
        sim.set_state(&u, view.velocity(), 0.01).unwrap();
        assert_eq!(sim.probe(&tip).unwrap(), p);
        assert!(sim.view(false).energies().is_none());
        // A refreshed view is the view taken afresh.
        let mut old = view;
        sim.refresh_view(&mut old, false);
        let new = sim.view(false);
        assert_eq!((old.displacement(), old.velocity(), old.time(), old.deformed_surface()), (new.displacement(), new.velocity(), new.time(), new.deformed_surface()));
        assert!(old.energies().is_none());
    }

    /// The per-body precomputation is built once and shared by the simulation's views.
    #[test]
    fn views_share_the_surface_levels() {
        let sim = beam();
        let first = sim.view(false);
        assert!(!first.surface_levels_ready());
        let nmax = sim.body().max_level();
        assert_eq!(first.surface_at_level(nmax).unwrap(), sim.deformed_surface());
        assert!(sim.view(false).surface_levels_ready());
        let cam = Camera::look_at([0.5, -2.0, 0.1], [0.5, 0.1, 0.1], 45.0, 480.0);
        let params = RenderParams::default();
        let (out, setup) = first.surface_for_camera(&cam, &params).unwrap();
        assert_eq!(setup, 0.0);
        assert_eq!(out.positions.len(), sim.deformed_surface().len());
    }
}
