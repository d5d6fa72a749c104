//! Errors of obstacles and contact, each saying how to fix the input.

use crate::geometry::mesh::MeshError;
use thiserror::Error;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum ContactError {
    #[error("an obstacle needs a name (a non-empty string) to be posed and to report its force")]
    EmptyName,
    #[error("there is already an obstacle named {0:?}: give each obstacle its own name (or remove_obstacle the old one first)")]
    DuplicateName(String),
    #[error("no obstacle named {name:?}; the obstacles are {known:?}")]
    NoObstacle { name: String, known: Vec<String> },
    #[error("friction of obstacle {name:?} must be a finite number >= 0 (the Coulomb coefficient: 0 frictionless, 0.1-0.5 for tissue on steel), got {value}")]
    Friction { name: String, value: f64 },
    #[error("{what} of obstacle {name:?} must be finite and > 0 (m), got {value}")]
    Positive { name: String, what: &'static str, value: f64 },
    #[error("{what} of obstacle {name:?} must be finite, got {value:?}")]
    NonFinite { name: String, what: &'static str, value: Vec<f64> },
    #[error("the plane normal of obstacle {name:?} has length {length:e}: give a non-zero normal (it is normalised), pointing out of the obstacle towards the body")]
    PlaneNormal { name: String, length: f64 },
    #[error("the box of obstacle {name:?} is empty: lo {lo:?} must be below hi {hi:?} on every axis")]
    BoxExtent { name: String, lo: [f64; 3], hi: [f64; 3] },
    #[error("mesh obstacle {name:?}: {source}; a mesh obstacle must be a closed, non-degenerate triangle surface (its signed distance needs an inside)")]
    Mesh { name: String, source: MeshError },
    #[error("keyframes need at least one [t, x, y, z] row")]
    NoKeyframes,
    #[error("keyframe {index} {frame:?} is not finite: every [t, x, y, z] must be a finite number")]
    KeyframeNotFinite { index: usize, frame: [f64; 4] },
    #[error("keyframes must have strictly increasing times: keyframe {index} is at t = {time} s, not after the previous one at {previous} s; sort them by time and drop repeated times")]
    KeyframesOutOfOrder { index: usize, time: f64, previous: f64 },
    #[error("rotation {rotation:?} is not a rotation matrix (orthonormal to 1e-6 with determinant +1): pass a proper rotation, row-major 3x3")]
    Rotation { rotation: [f64; 9] },
    #[error("obstacle {name:?} follows keyframes: it cannot also be posed from outside; create it without motion (or motion = \"driven\") to pose it every step")]
    NotDriven { name: String },
    #[error("obstacle {name:?} starts {depth:.3e} m deep inside the body (more than {limit:.3e} m, one fine cell): only shallow overlaps are pushed out by the first step; move the obstacle out of the body before adding it")]
    StartsInside { name: String, depth: f64, limit: f64 },
    #[error("obstacle {name:?} would move {distance:.3e} m in one step of {dt} s, more than one fine cell ({limit:.3e} m), and could pass through the surface between two steps: use a smaller dt, move it in smaller increments (one pose per step), or slow the keyframes")]
    TooFast { name: String, distance: f64, dt: f64, limit: f64 },
    #[error("invalid contact parameter: {0}")]
    Params(String),
    #[error("contact in a static solve needs the linear law (the nonlinear laws' Newton iterations do not take contact rows): run time steps with damping to reach rest, or use law \"linear\"")]
    NonlinearStatic,
    #[error("obstacle {name:?} has no surface point within its grasp margin of {margin:.3e} m: move the tool onto the body (touching it) before closing, or grasp with a larger margin")]
    NothingToGrasp { name: String, margin: f64 },
    #[error("obstacle {name:?} already holds {points} grasped points: release it before closing it again")]
    AlreadyGrasping { name: String, points: usize },
    #[error("the grasp margin of obstacle {name:?} must be finite and >= 0 (m; the default is one fine cell), got {value}")]
    GraspMargin { name: String, value: f64 },
    #[error("no haptic model for obstacle {name:?}: it had no contact point in the last step (the device feels no force: return zero), or no step ran since the obstacle was added")]
    NoHaptics { name: String },
}
