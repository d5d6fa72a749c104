//! Contact with rigid obstacles and tools (planes, spheres, capsules, boxes, closed
//! meshes): non-penetration and Coulomb friction on the embedded surface points, solved
//! inside the implicit step with the body's own multigrid-preconditioned CG, and the force
//! a haptic device feels.
//!
//! ```text
//! shape    (signed distance and normal of each shape; mesh_sdf: closed meshes)
//! motion   (fixed, keyframes, driven poses)
//! obstacle (a named, validated shape with friction and motion)
//! solver   (detection on the surface points, the augmented-Lagrangian loop, the reports)
//! grasp    (a closed tool's bilateral constraints on the points in its jaws)
//! haptics  (the compliance of the last step's contact points; a tool force for a new pose)
//! ```
//!
//! The simulation's hooks (`simulation/contact_hooks.rs`) build the points from the
//! embedding, pose the obstacles over each step and hand the solver the body's CG.

mod error;
pub mod grasp;
pub mod haptics;
mod mesh_sdf;
pub mod motion;
mod obstacle;
pub mod shape;
pub mod solver;

pub use error::ContactError;
pub use grasp::Grasp;
pub use haptics::HapticModel;
pub use mesh_sdf::MeshSdf;
pub use motion::{Motion, Pose};
pub use obstacle::{Obstacle, ShapeSpec};
pub use shape::{Distance, Shape};
pub use solver::{ActiveContact, ContactOperator, ContactOutcome, ContactParams, ContactPoint, Method, ObstacleReport};

use std::collections::HashMap;

/// The obstacles of a simulation and what contact kept from the last solve.
#[derive(Debug, Clone, Default)]
pub struct ContactSet {
    pub obstacles: Vec<Obstacle>,
    pub params: ContactParams,
    /// Per obstacle, the last solve's forces by surface point (the next solve's start).
    pub(crate) warm: Vec<HashMap<u32, [f64; 3]>>,
    /// The last solve's outcome (`None` before the first, or when there are no obstacles).
    pub last: Option<ContactOutcome>,
    /// The haptic models of the last step, per obstacle (when asked for).
    pub(crate) haptics: Vec<Option<HapticModel>>,
    /// Build haptic models after each step.
    pub haptics_enabled: bool,
    /// The obstacles' poses at the end of the step being solved (applied when it succeeds).
    pub(crate) pending: Option<Vec<Pose>>,
    /// Per obstacle, the points it holds while closed (`None`: open).
    pub(crate) grasps: Vec<Option<Grasp>>,
}

impl ContactSet {
    pub fn index(&self, name: &str) -> Result<usize, ContactError> {
        self.obstacles.iter().position(|o| o.name == name).ok_or_else(|| ContactError::NoObstacle { name: name.to_string(), known: self.names() })
    }

    pub fn names(&self) -> Vec<String> {
        self.obstacles.iter().map(|o| o.name.clone()).collect()
    }

    pub fn push(&mut self, o: Obstacle) -> Result<(), ContactError> {
        if self.obstacles.iter().any(|x| x.name == o.name) {
            return Err(ContactError::DuplicateName(o.name));
        }
        self.obstacles.push(o);
        self.warm.push(HashMap::new());
        self.haptics.push(None);
        self.grasps.push(None);
        Ok(())
    }

    pub fn remove(&mut self, name: &str) -> Result<Obstacle, ContactError> {
        let i = self.index(name)?;
        if i < self.warm.len() {
            self.warm.remove(i);
        }
        if i < self.haptics.len() {
            self.haptics.remove(i);
        }
        if i < self.grasps.len() {
            self.grasps.remove(i);
        }
        self.last = None;
        Ok(self.obstacles.remove(i))
    }

    /// The last solve's report of an obstacle (zero before any contact).
    pub fn report(&self, name: &str) -> Result<ObstacleReport, ContactError> {
        let i = self.index(name)?;
        Ok(self.last.as_ref().and_then(|l| l.reports.get(i).cloned()).unwrap_or_default())
    }
}
