//! The one mapping from core errors to Python exceptions (the classes of `octoflex.errors`).
//!
//! Entry points return `Result<T, Error>` from the core (through the `From` conversions
//! below) and `?` turns an [`Error`] into the `PyErr` of its class. A Rust panic becomes
//! `octoflex.InternalError` in [`guard`] instead of aborting or leaking a
//! `PanicException`.

use octoflex_core as core;
use pyo3::{PyErr, Python};
use std::panic::{catch_unwind, AssertUnwindSafe};

pyo3::import_exception!(octoflex.errors, InputError);
pyo3::import_exception!(octoflex.errors, MeshError);
pyo3::import_exception!(octoflex.errors, MaterialError);
pyo3::import_exception!(octoflex.errors, MemoryLimitError);
pyo3::import_exception!(octoflex.errors, ConvergenceError);
pyo3::import_exception!(octoflex.errors, DivergenceError);
pyo3::import_exception!(octoflex.errors, SingularSystemError);
pyo3::import_exception!(octoflex.errors, StateFileError);
pyo3::import_exception!(octoflex.errors, BusyError);
pyo3::import_exception!(octoflex.errors, InternalError);

/// Every error the binding raises.
#[derive(Debug)]
pub enum Error {
    Body(core::BodyError),
    Material(core::MaterialError),
    Simulation(core::SimulationError),
    Snapshot(core::SnapshotError),
    Render(core::RenderError),
    World(core::WorldError),
    /// An argument the binding could not convert (shape, type, unknown name).
    Input(String),
    /// Another thread holds the simulation and the caller asked not to wait.
    Busy,
    /// A panic or a broken invariant: a bug.
    Internal(String),
}

impl From<core::BodyError> for Error {
    fn from(e: core::BodyError) -> Self {
        Self::Body(e)
    }
}
impl From<core::MeshError> for Error {
    fn from(e: core::MeshError) -> Self {
        Self::Body(e.into())
    }
}
impl From<core::MaterialError> for Error {
    fn from(e: core::MaterialError) -> Self {
        Self::Material(e)
    }
}
impl From<core::SimulationError> for Error {
    fn from(e: core::SimulationError) -> Self {
        match e {
            core::SimulationError::Material(m) => Self::Material(m),
            other => Self::Simulation(other),
        }
    }
}
impl From<core::SnapshotError> for Error {
    fn from(e: core::SnapshotError) -> Self {
        Self::Snapshot(e)
    }
}
impl From<core::RenderError> for Error {
    fn from(e: core::RenderError) -> Self {
        Self::Render(e)
    }
}

impl From<Error> for PyErr {
    fn from(e: Error) -> PyErr {
        use core::SimulationError as S;
        match e {
            Error::Body(core::BodyError::Mesh(m)) => MeshError::new_err(m.to_string()),
            Error::Body(b @ core::BodyError::TooLarge { .. }) => MemoryLimitError::new_err(b.to_string()),
            Error::Body(b) => InputError::new_err(b.to_string()),
            Error::Material(m) => MaterialError::new_err(m.to_string()),
            Error::Simulation(s @ (S::NoConvergence { .. } | S::NewtonNoConvergence { .. } | S::StepNoConvergence { .. })) => ConvergenceError::new_err(s.to_string()),
            Error::Simulation(s @ (S::Diverged { .. } | S::StepFailed { .. })) => DivergenceError::new_err(s.to_string()),
            Error::Simulation(s @ (S::Direct(_) | S::Unconstrained)) => SingularSystemError::new_err(s.to_string()),
            Error::Simulation(s @ S::Contact(core::contact::ContactError::Mesh { .. })) => MeshError::new_err(s.to_string()),
            Error::Simulation(s) => InputError::new_err(s.to_string()),
            Error::Snapshot(s) => StateFileError::new_err(s.to_string()),
            Error::Render(r) => InputError::new_err(r.to_string()),
            // A body's own error keeps its class, the body's index in front.
            Error::World(core::WorldError::Body { index, source }) => {
                let e: PyErr = Error::from(source).into();
                Python::attach(|py| PyErr::from_type(e.get_type(py), format!("body {index}: {}", e.value(py))))
            }
            Error::World(w @ core::WorldError::StepFailed { .. }) => DivergenceError::new_err(w.to_string()),
            Error::World(w) => InputError::new_err(w.to_string()),
            Error::Input(s) => InputError::new_err(s),
            Error::Busy => BusyError::new_err(
                "another thread is using this simulation (stepping, solving or changing it) and blocking=False was passed: \
                 call again once that call returns, or leave blocking=True (the default) to wait for it",
            ),
            Error::Internal(s) => InternalError::new_err(format!("internal error in octoflex (please report it): {s}")),
        }
    }
}

/// Runs `f`, turning a panic into [`Error::Internal`].
pub fn guard<T>(f: impl FnOnce() -> Result<T, Error>) -> Result<T, Error> {
    catch_unwind(AssertUnwindSafe(f)).unwrap_or_else(|payload| {
        let msg = payload
            .downcast_ref::<String>()
            .cloned()
            .or_else(|| payload.downcast_ref::<&str>().map(|s| s.to_string()))
            .unwrap_or_else(|| "unknown panic".into());
        Err(Error::Internal(msg))
    })
}
