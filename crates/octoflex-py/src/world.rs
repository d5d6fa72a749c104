//! `World`: several `Simulation`s stepped together and kept from passing through each
//! other (the core's `WorldContact`). Converts only: the bodies stay the Python
//! `Simulation` objects, locked together for a step (see `sync::write_all`).

use crate::errors::Error;
use crate::simulation::Simulation;
use crate::sync::{write_all, Publisher, Wait};
use octoflex_core as core;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyTuple};
use std::sync::Mutex;

/// Several simulations stepped together (see docs/contact.md, "Two bodies").
#[pyclass(module = "octoflex._core", frozen)]
pub struct World {
    bodies: Mutex<Vec<Py<Simulation>>>,
    contact: Mutex<core::WorldContact>,
}

fn unpoison<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

fn pair<'py>(py: Python<'py>, p: &core::PairReport) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("a", p.a)?;
    d.set_item("b", p.b)?;
    d.set_item("points", p.points)?;
    d.set_item("force", p.force.to_vec())?;
    d.set_item("max_penetration", p.max_penetration)?;
    d.set_item("sticking", p.sticking)?;
    Ok(d)
}

fn step_info<'py>(py: Python<'py>, info: &core::WorldStepInfo) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("iterations", info.iterations)?;
    d.set_item("converged", info.converged)?;
    d.set_item("cg_iterations", info.cg_iterations.clone())?;
    d.set_item("residuals", info.residuals.clone())?;
    d.set_item("cg_converged", info.cg_converged.clone())?;
    d.set_item("wall_time", info.wall_time)?;
    d.set_item("detection_time", info.detection_time)?;
    d.set_item("tolerance", info.tolerance)?;
    d.set_item("time", info.time)?;
    let pairs = PyList::empty(py);
    for p in &info.pairs {
        pairs.append(pair(py, p)?)?;
    }
    d.set_item("pairs", pairs)?;
    Ok(d)
}

impl World {
    fn snapshot(&self, py: Python<'_>) -> Vec<Py<Simulation>> {
        unpoison(&self.bodies).iter().map(|b| b.clone_ref(py)).collect()
    }

    /// Runs `f` on the core simulations of `bodies`, all locked, then publishes their views.
    fn with_bodies<T: Send>(py: Python<'_>, bodies: &[Py<Simulation>], wait: Wait, f: impl FnOnce(&mut [&mut core::Simulation]) -> Result<T, Error> + Send) -> Result<T, Error> {
        let sims: Vec<&Simulation> = bodies.iter().map(|b| b.get()).collect();
        let publishers: Vec<Box<dyn Fn(&core::Simulation, Option<core::StateView>) -> core::StateView + Sync + '_>> =
            sims.iter().map(|s| Box::new(move |sim: &core::Simulation, spare| s.publish(sim, spare)) as Box<_>).collect();
        let items: Vec<Publisher<'_, core::Simulation, core::StateView>> = sims.iter().zip(&publishers).map(|(s, p)| (s.shared(), &**p)).collect();
        write_all(py, &items, wait, f)
    }
}

#[pymethods]
impl World {
    /// A world of the simulations `bodies` (each added as by `add`); `friction` the
    /// Coulomb coefficient between every pair of bodies (0: frictionless; one pair's own:
    /// `set_friction`).
    #[new]
    #[pyo3(signature = (bodies=None, friction=0.0))]
    fn new(py: Python<'_>, bodies: Option<Vec<Py<Simulation>>>, friction: f64) -> PyResult<Self> {
        let mut contact = core::WorldContact::default();
        contact.params.friction = friction;
        contact.params.validate().map_err(Error::World)?;
        let w = World { bodies: Mutex::new(Vec::new()), contact: Mutex::new(contact) };
        for b in bodies.unwrap_or_default() {
            w.add(py, b)?;
        }
        Ok(w)
    }

    /// Adds a simulation as the next body and returns its index. Refuses the same
    /// simulation twice, a body at another time than the others, and bodies that overlap
    /// by more than the contact tolerance.
    fn add(&self, py: Python<'_>, sim: Py<Simulation>) -> PyResult<usize> {
        let mut bodies = self.snapshot(py);
        let index = bodies.len();
        if let Some(first) = bodies.iter().position(|b| b.is(&sim)) {
            return Err(Error::World(core::WorldError::SameBody { first, second: index }).into());
        }
        if let Some(b) = bodies.first() {
            let (t0, t) = (b.get().shared().view().time(), sim.get().shared().view().time());
            if t != t0 {
                return Err(Error::World(core::WorldError::Time { index, time: t, world: t0 }).into());
            }
        }
        bodies.push(sim.clone_ref(py));
        let contact = unpoison(&self.contact).clone();
        World::with_bodies(py, &bodies, Wait::Yes, |sims| {
            let refs: Vec<&core::Simulation> = sims.iter().map(|s| &**s).collect();
            contact.check_separate(&refs).map_err(Error::World)
        })?;
        unpoison(&self.bodies).push(sim);
        Ok(index)
    }

    /// The simulations, in the order they were added.
    #[getter]
    fn bodies(&self, py: Python<'_>) -> Vec<Py<Simulation>> {
        self.snapshot(py)
    }

    /// One step of `dt` seconds of every body, the contact between them solved (see
    /// docs/contact.md). Returns a dict: iterations, converged, cg_iterations, residuals
    /// and cg_converged (per body: its CG over the step, its last solve's relative residual
    /// and convergence), wall_time, detection_time, tolerance (m), time, pairs (a list of
    /// dicts a, b, points, sticking (of the points), force: body b's force on body a (N),
    /// max_penetration (m)). A failed step keeps
    /// every body's state. With `blocking=False`, raises `BusyError` rather than waiting
    /// for another thread's call on one of the bodies.
    #[pyo3(signature = (dt, blocking=true))]
    fn step<'py>(&self, py: Python<'py>, dt: f64, blocking: bool) -> PyResult<Bound<'py, PyDict>> {
        let bodies = self.snapshot(py);
        let contact = &self.contact;
        let info = World::with_bodies(py, &bodies, Wait::from_blocking(blocking), |sims| unpoison(contact).step_bodies(sims, dt).map_err(Error::World))?;
        step_info(py, &info)
    }

    /// The last step's contact between each pair of bodies (see `step`); empty before.
    fn contacts<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        let pairs = unpoison(&self.contact).last.as_ref().map(|l| l.pairs.clone()).unwrap_or_default();
        let out = PyList::empty(py);
        for p in &pairs {
            out.append(pair(py, p)?)?;
        }
        Ok(out)
    }

    /// Contact between the bodies: `tolerance` (m; None: 1 % of the smallest fine cell),
    /// `stiffness_factor` (the augmented Lagrangian's ρ over the points' stiffness),
    /// `max_iterations` (outer iterations), `force_tolerance` (relative change of the
    /// multipliers to stop).
    #[pyo3(signature = (tolerance=None, stiffness_factor=0.2, max_iterations=50, force_tolerance=1e-2))]
    fn set_contact(&self, tolerance: Option<f64>, stiffness_factor: f64, max_iterations: usize, force_tolerance: f64) -> PyResult<()> {
        let mut contact = unpoison(&self.contact);
        let p = core::WorldParams { tolerance, stiffness_factor, max_iterations, force_tolerance, friction: contact.params.friction };
        p.validate().map_err(Error::World)?;
        contact.params = p;
        Ok(())
    }

    /// Sets the Coulomb coefficient between bodies `a` and `b` (indices, either order), or,
    /// with neither given, between every pair without its own.
    #[pyo3(signature = (friction, a=None, b=None))]
    fn set_friction(&self, py: Python<'_>, friction: f64, a: Option<usize>, b: Option<usize>) -> PyResult<()> {
        let count = self.snapshot(py).len();
        let mut contact = unpoison(&self.contact);
        match (a, b) {
            (None, None) => {
                let p = core::WorldParams { friction, ..contact.params };
                p.validate().map_err(Error::World)?;
                contact.params = p;
            }
            (Some(a), Some(b)) => {
                for index in [a, b] {
                    if index >= count {
                        return Err(Error::World(core::WorldError::NoBody { index, count }).into());
                    }
                }
                contact.set_pair_friction(a, b, friction).map_err(Error::World)?;
            }
            _ => return Err(Error::Input("set_friction takes both bodies a and b (one pair) or neither (every pair)".into()).into()),
        }
        Ok(())
    }

    /// The Coulomb coefficient between bodies `a` and `b`.
    fn friction(&self, py: Python<'_>, a: usize, b: usize) -> PyResult<f64> {
        let count = self.snapshot(py).len();
        for index in [a, b] {
            if index >= count {
                return Err(Error::World(core::WorldError::NoBody { index, count }).into());
            }
        }
        Ok(unpoison(&self.contact).friction(a, b))
    }

    /// Adds the same obstacle to every body, as `Simulation.add_obstacle` (each body then
    /// reports its own contact with it in `Simulation.contacts()`).
    #[pyo3(signature = (name, shape, friction=0.0, motion=None, **params))]
    fn add_obstacle(&self, py: Python<'_>, name: &str, shape: &str, friction: f64, motion: Option<&Bound<'_, PyAny>>, params: Option<&Bound<'_, PyDict>>) -> PyResult<()> {
        let args = PyTuple::new(py, [name.into_pyobject(py)?.into_any(), shape.into_pyobject(py)?.into_any(), friction.into_pyobject(py)?.into_any(), motion.map_or_else(|| py.None().into_bound(py), |m| m.clone())])?;
        for b in self.snapshot(py) {
            b.bind(py).call_method("add_obstacle", &args, params)?;
        }
        Ok(())
    }

    fn __len__(&self) -> usize {
        unpoison(&self.bodies).len()
    }
}
