//! Obstacles and haptics: `Simulation.add_obstacle`, `set_obstacle_pose`, `contacts`,
//! `set_contact`, `tool_force`, their conversions, and the `HapticModel` class. Converts only.

use crate::conversion::{self as conv, mesh_arrays, vec3};
use crate::simulation::Simulation;
use crate::sync::Wait;
use crate::errors::{guard, Error};
use octoflex_core::contact::{ContactOutcome, ContactParams, HapticModel as CoreHaptic, Method, Motion, ShapeSpec};
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// The parameters each shape takes (the keyword arguments of `add_obstacle`).
const PARAMS: [(&str, &[&str]); 5] =
    [("plane", &["point", "normal"]), ("sphere", &["center", "radius"]), ("capsule", &["a", "b", "radius"]), ("box", &["lo", "hi"]), ("mesh", &["vertices", "triangles"])];

fn get<'py>(params: &Bound<'py, PyDict>, shape: &str, key: &str) -> PyResult<Bound<'py, PyAny>> {
    params.get_item(key)?.ok_or_else(|| Error::Input(format!("a {shape} obstacle needs {key}= (it takes {:?})", PARAMS.iter().find(|p| p.0 == shape).map_or(&[][..], |p| p.1))).into())
}

fn point(params: &Bound<'_, PyDict>, shape: &str, key: &str) -> PyResult<[f64; 3]> {
    let v: Vec<f64> = get(params, shape, key)?.extract().map_err(|_| Error::Input(format!("{key} of a {shape} obstacle must be 3 numbers (m)")))?;
    Ok(vec3(&v, key)?)
}

fn number(params: &Bound<'_, PyDict>, shape: &str, key: &str) -> PyResult<f64> {
    Ok(get(params, shape, key)?.extract().map_err(|_| Error::Input(format!("{key} of a {shape} obstacle must be a number (m)")))?)
}

/// A shape from its name and keyword parameters (unknown keys refused).
pub fn shape_spec(py: Python<'_>, shape: &str, params: Option<&Bound<'_, PyDict>>) -> PyResult<ShapeSpec> {
    let empty = PyDict::new(py);
    let params = params.unwrap_or(&empty);
    let Some((_, allowed)) = PARAMS.iter().find(|p| p.0 == shape) else {
        return Err(Error::Input(format!("unknown obstacle shape {shape:?}: use one of {:?}", PARAMS.map(|p| p.0))).into());
    };
    for k in params.keys() {
        let k: String = k.extract()?;
        if !allowed.contains(&k.as_str()) {
            return Err(Error::Input(format!("a {shape} obstacle takes {allowed:?}, not {k:?}")).into());
        }
    }
    Ok(match shape {
        "plane" => ShapeSpec::Plane { point: point(params, shape, "point")?, normal: point(params, shape, "normal")? },
        "sphere" => ShapeSpec::Sphere { center: point(params, shape, "center")?, radius: number(params, shape, "radius")? },
        "capsule" => ShapeSpec::Capsule { a: point(params, shape, "a")?, b: point(params, shape, "b")?, radius: number(params, shape, "radius")? },
        "box" => ShapeSpec::Box { lo: point(params, shape, "lo")?, hi: point(params, shape, "hi")? },
        _ => {
            let (vertices, triangles) = mesh_arrays(&get(params, shape, "vertices")?, &get(params, shape, "triangles")?)?;
            ShapeSpec::Mesh { vertices, triangles }
        }
    })
}

/// `None` or "fixed": fixed; "driven": posed each step; else keyframes, a `(k, 4)` array-like
/// of `[t, x, y, z]` rows.
pub fn motion(m: Option<&Bound<'_, PyAny>>) -> PyResult<Motion> {
    let Some(m) = m.filter(|m| !m.is_none()) else { return Ok(Motion::Fixed) };
    if let Ok(s) = m.extract::<String>() {
        return match s.as_str() {
            "fixed" => Ok(Motion::Fixed),
            "driven" => Ok(Motion::Driven),
            _ => Err(Error::Input(format!("motion must be \"fixed\", \"driven\" or keyframes [[t, x, y, z], ...], got {s:?}")).into()),
        };
    }
    let rows: Vec<Vec<f64>> = m.extract().map_err(|_| Error::Input("motion keyframes must be a (k, 4) array of [t, x, y, z] rows (s, m)".into()))?;
    let mut frames = Vec::with_capacity(rows.len());
    for (i, r) in rows.iter().enumerate() {
        if r.len() != 4 {
            return Err(Error::Input(format!("keyframe {i} has {} values: each is [t, x, y, z]", r.len())).into());
        }
        frames.push([r[0], r[1], r[2], r[3]]);
    }
    Ok(Motion::keyframes(frames).map_err(|e| Error::Simulation(e.into()))?)
}

/// Contact parameters from `set_contact`'s arguments.
pub fn params(tolerance: Option<f64>, stiffness_factor: f64, max_iterations: usize, method: &str) -> Result<ContactParams, Error> {
    let method = Method::parse(method).ok_or_else(|| Error::Input(format!("unknown contact method {method:?}: use \"augmented_lagrangian\" (the default) or \"penalty\" (a comparison only)")))?;
    Ok(ContactParams { tolerance, stiffness_factor, max_iterations, method, ..Default::default() })
}

/// `{name: {"points", "force", "max_penetration"}}` of the last solve.
pub fn reports<'py>(py: Python<'py>, names: &[String], last: Option<&ContactOutcome>) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for (i, n) in names.iter().enumerate() {
        let r = last.and_then(|l| l.reports.get(i).cloned()).unwrap_or_default();
        let e = PyDict::new(py);
        e.set_item("points", r.points)?;
        e.set_item("force", r.force.to_vec())?;
        e.set_item("max_penetration", r.max_penetration)?;
        d.set_item(n, e)?;
    }
    Ok(d)
}

/// What the last contact solve did: iterations, CG iterations, converged, tolerance (m).
pub fn solve_info<'py>(py: Python<'py>, last: Option<&ContactOutcome>) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let l = last.cloned().unwrap_or_default();
    d.set_item("iterations", l.iterations)?;
    d.set_item("cg_iterations", l.cg_iterations)?;
    d.set_item("converged", l.converged)?;
    d.set_item("tolerance", l.tolerance)?;
    Ok(d)
}

/// The contact compliance of one obstacle's points after a step: `force(position)` is the
/// force (N) the tool feels with its reference point at `position`, solved on the last
/// step's compliance (a few microseconds to a millisecond; safe to call from a device
/// thread while another thread steps the simulation). See docs/contact.md.
#[pyclass(module = "octoflex._core", frozen)]
pub struct HapticModel {
    pub inner: CoreHaptic,
}

#[pymethods]
impl HapticModel {
    /// The force (3,) the tool feels at `position` (3,), N.
    fn force(&self, py: Python<'_>, position: Vec<f64>) -> PyResult<Vec<f64>> {
        let p = vec3(&position, "position")?;
        let inner = &self.inner;
        Ok(py.detach(|| guard(|| Ok(inner.force(p))))?.to_vec())
    }

    /// Contact points in the model.
    #[getter]
    fn points(&self) -> usize {
        self.inner.points()
    }

    /// The tool's reference point at the end of the step the model comes from (m).
    #[getter]
    fn position(&self) -> Vec<f64> {
        self.inner.position.to_vec()
    }
}

#[pymethods]
impl Simulation {
    /// Adds a rigid obstacle: `shape` "plane" (point=, normal=), "sphere" (center=, radius=),
    /// "capsule" (a=, b=, radius=), "box" (lo=, hi=) or "mesh" (vertices= (n, 3) float64,
    /// triangles= (m, 3) int64, closed); Coulomb `friction` >= 0; `motion` None (fixed),
    /// "driven" (set_obstacle_pose before steps) or keyframes (k, 4) `[t, x, y, z]` of the
    /// shape's reference point. See docs/contact.md.
    #[pyo3(signature = (name, shape, friction=0.0, motion=None, **params))]
    fn add_obstacle(&self, py: Python<'_>, name: &str, shape: &str, friction: f64, motion: Option<&Bound<'_, PyAny>>, params: Option<&Bound<'_, PyDict>>) -> PyResult<()> {
        let (spec, motion) = (crate::contact::shape_spec(py, shape, params)?, crate::contact::motion(motion)?);
        Ok(self.write(py, Wait::Yes, |sim| Ok(sim.add_obstacle(name, spec, friction, motion)?))?)
    }

    fn remove_obstacle(&self, py: Python<'_>, name: &str) -> PyResult<()> {
        Ok(self.write(py, Wait::Yes, |sim| Ok(sim.remove_obstacle(name)?))?)
    }

    /// Poses an obstacle for the end of the next step: reference point `position` (3,),
    /// optional `rotation` (3, 3) about it and `velocity` (3,) over the step.
    #[pyo3(signature = (name, position, rotation=None, velocity=None))]
    fn set_obstacle_pose(&self, py: Python<'_>, name: &str, position: Vec<f64>, rotation: Option<Vec<Vec<f64>>>, velocity: Option<Vec<f64>>) -> PyResult<()> {
        let p = vec3(&position, "position")?;
        let r = rotation.map(|r| conv::rotation(&r)).transpose()?;
        let v = velocity.map(|v| vec3(&v, "velocity")).transpose()?;
        Ok(self.write(py, Wait::Yes, |sim| Ok(sim.set_obstacle_pose(name, p, r, v)?))?)
    }

    /// `{name: {"points": n, "force": [fx, fy, fz], "max_penetration": d}}` of the last
    /// step: the force (N) the obstacle exerts on the body, its deepest penetration (m).
    fn contacts<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let (names, last) = self.read(py, |sim| Ok((sim.obstacle_names(), sim.contact_outcome().cloned())))?;
        crate::contact::reports(py, &names, last.as_ref())
    }

    /// The last contact solve: iterations, cg_iterations, converged, tolerance (m).
    fn contact_info<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let last = self.read(py, |sim| Ok(sim.contact_outcome().cloned()))?;
        crate::contact::solve_info(py, last.as_ref())
    }

    /// The force (3,) the body exerted on obstacle `name` in the last step (N).
    fn tool_force(&self, py: Python<'_>, name: &str) -> PyResult<Vec<f64>> {
        Ok(self.read(py, |sim| Ok(sim.tool_force(name)?.to_vec()))?)
    }

    /// Contact solve: penetration `tolerance` (m, None: 1 % of the fine cell), the
    /// multiplier stiffness factor, outer iterations, method ("augmented_lagrangian", "penalty").
    #[pyo3(signature = (tolerance=None, stiffness_factor=10.0, max_iterations=30, method="augmented_lagrangian", haptics=false))]
    fn set_contact(&self, py: Python<'_>, tolerance: Option<f64>, stiffness_factor: f64, max_iterations: usize, method: &str, haptics: bool) -> PyResult<()> {
        let p = crate::contact::params(tolerance, stiffness_factor, max_iterations, method)?;
        Ok(self.write(py, Wait::Yes, |sim| {
            sim.set_haptics(haptics);
            Ok(sim.set_contact_params(p)?)
        })?)
    }

    /// The haptic model of obstacle `name` from the last step (needs set_contact(haptics=True)).
    fn haptic_model(&self, py: Python<'_>, name: &str) -> PyResult<HapticModel> {
        Ok(crate::contact::HapticModel { inner: self.read(py, |sim| Ok(sim.haptic_model(name)?))? })
    }

}
