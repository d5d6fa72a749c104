//! Material regions of a `Simulation`: `{label: Material}` mappings to and from the core's
//! `(label, Material)` list.

use crate::errors::Error;
use crate::material::Material;
use octoflex_core as core;
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict};

/// `{label (int): Material}` as the core's regions, in the mapping's order.
pub fn from_dict(regions: Option<&Bound<'_, PyDict>>) -> Result<Vec<(i64, core::Material)>, Error> {
    let Some(d) = regions else { return Ok(Vec::new()) };
    let mut out = Vec::with_capacity(d.len());
    for (k, v) in d.iter() {
        let label = if k.is_instance_of::<PyBool>() { None } else { k.extract::<i64>().ok() };
        let (Some(label), Ok(m)) = (label, v.cast::<Material>()) else {
            return Err(Error::Input(format!(
                "regions must map label values (int) to Material, e.g. {{4: Material(young=5e4)}}; got {} -> {}",
                k.repr().map_or("?".into(), |r| r.to_string()),
                v.get_type().name().map_or("?".into(), |n| n.to_string())
            )));
        };
        out.push((label, m.get().inner));
    }
    Ok(out)
}

/// The core's regions as `{label: Material}`.
pub fn to_dict<'py>(py: Python<'py>, regions: &[(i64, core::Material)]) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for (label, m) in regions {
        d.set_item(label, Material { inner: *m })?;
    }
    Ok(d)
}

/// Every label of the body with the material its cells get (its region's or the default);
/// empty for a body without labels.
pub fn per_label(sim: &core::Simulation) -> Vec<(i64, core::Material)> {
    let Some(lf) = sim.body().labels.as_ref() else { return Vec::new() };
    lf.labels.iter().map(|&label| (label, sim.regions().iter().find(|r| r.0 == label).map_or(*sim.material(), |r| r.1))).collect()
}
