//! The one mapping from core errors to Python exceptions (defined in `octoflex.errors`).

use octoflex_core as core;
use pyo3::prelude::*;
use pyo3::types::PyType;

/// Every error the binding can raise.
#[derive(Debug)]
pub enum CoreError {
    Body(core::BodyError),
    Material(core::MaterialError),
    Simulation(core::SimulationError),
    Snapshot(core::SnapshotError),
    Adaptive(core::adaptivity::AdaptiveError),
    Input(String),
    Internal(String),
}

impl From<core::BodyError> for CoreError {
    fn from(e: core::BodyError) -> Self {
        Self::Body(e)
    }
}
impl From<core::MaterialError> for CoreError {
    fn from(e: core::MaterialError) -> Self {
        Self::Material(e)
    }
}
impl From<core::SimulationError> for CoreError {
    fn from(e: core::SimulationError) -> Self {
        match e {
            core::SimulationError::Material(m) => Self::Material(m),
            other => Self::Simulation(other),
        }
    }
}

impl From<core::SnapshotError> for CoreError {
    fn from(e: core::SnapshotError) -> Self {
        Self::Snapshot(e)
    }
}

fn exception<'py>(py: Python<'py>, name: &str) -> Bound<'py, PyType> {
    py.import("octoflex.errors")
        .and_then(|m| m.getattr(name))
        .and_then(|t| t.cast_into::<PyType>().map_err(Into::into))
        .unwrap_or_else(|_| py.get_type::<pyo3::exceptions::PyRuntimeError>())
}

pub fn py_err(py: Python<'_>, e: CoreError) -> PyErr {
    let (name, msg) = match &e {
        CoreError::Body(core::BodyError::Mesh(m)) => ("MeshError", m.to_string()),
        CoreError::Body(b @ core::BodyError::TooLarge { .. }) => ("MemoryLimitError", b.to_string()),
        CoreError::Body(b) => ("InputError", b.to_string()),
        CoreError::Material(m) => ("MaterialError", m.to_string()),
        CoreError::Simulation(s @ core::SimulationError::NoConvergence { .. }) => ("ConvergenceError", s.to_string()),
        CoreError::Simulation(s @ core::SimulationError::NewtonNoConvergence { .. }) => ("ConvergenceError", s.to_string()),
        CoreError::Simulation(s @ core::SimulationError::Diverged { .. }) => ("DivergenceError", s.to_string()),
        CoreError::Simulation(s @ core::SimulationError::Direct(_)) => ("SingularSystemError", s.to_string()),
        CoreError::Simulation(s @ core::SimulationError::Unconstrained) => ("SingularSystemError", s.to_string()),
        CoreError::Simulation(s) => ("InputError", s.to_string()),
        CoreError::Snapshot(s) => ("StateFileError", s.to_string()),
        CoreError::Adaptive(core::adaptivity::AdaptiveError::Material(m)) => ("MaterialError", m.to_string()),
        CoreError::Adaptive(a @ core::adaptivity::AdaptiveError::Diverged { .. }) => ("DivergenceError", a.to_string()),
        CoreError::Adaptive(a @ core::adaptivity::AdaptiveError::Unconstrained) => ("SingularSystemError", a.to_string()),
        CoreError::Adaptive(a) => ("InputError", a.to_string()),
        CoreError::Input(s) => ("InputError", s.clone()),
        CoreError::Internal(s) => ("InternalError", s.clone()),
    };
    PyErr::from_type(exception(py, name), msg)
}

pub fn internal_error(py: Python<'_>, msg: &str) -> PyErr {
    PyErr::from_type(exception(py, "InternalError"), format!("internal error in octoflex (please report it): {msg}"))
}
