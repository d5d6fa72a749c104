//! Thin PyO3 binding of `octoflex-core`: converts arguments, results and errors, nothing
//! else. One file per class (`body`, `material`, `simulation`, `adaptive`; a simulation's
//! material `regions`), the
//! module-level functions (`functions`), the conversions (`conversion`, `info`), the one
//! error mapping (`errors`) and the sharing of a simulation between threads (`sync`).
//!
//! Every entry point that runs core code does so inside `errors::guard`, so a Rust panic
//! becomes `octoflex.InternalError` instead of aborting or leaking a `PanicException`.

use octoflex_core as core;
use pyo3::prelude::*;

mod adaptive;
mod body;
mod contact;
mod conversion;
mod errors;
mod functions;
mod images;
mod info;
mod material;
mod regions;
mod simulation;
mod sync;
mod world;

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<body::Body>()?;
    m.add_class::<material::Material>()?;
    m.add_class::<simulation::Simulation>()?;
    m.add_class::<contact::HapticModel>()?;
    m.add_class::<world::World>()?;
    adaptive::register(m)?;
    functions::register(m)?;
    m.add("BASES", core::Basis::NAMES.to_vec())?;
    m.add("LAWS", core::Law::NAMES.to_vec())?;
    Ok(())
}
