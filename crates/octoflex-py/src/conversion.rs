//! Conversions between Python arguments and core values: arrays, names, cameras.
//!
//! Every conversion that can fail returns an [`Error::Input`] whose message names the
//! argument and says what to pass instead.

use crate::errors::Error;
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray2, PyArrayDescrMethods, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArray, PyUntypedArrayMethods};
use octoflex_core as core;
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// Rows of a float64 `(n, 3)` array.
pub fn rows3(a: &PyReadonlyArray2<'_, f64>, what: &str) -> Result<Vec<[f64; 3]>, Error> {
    let v = a.as_array();
    if v.ncols() != 3 {
        return Err(Error::Input(format!("{what} must have shape (n, 3), got {:?}", v.shape())));
    }
    Ok(v.rows().into_iter().map(|r| [r[0], r[1], r[2]]).collect())
}

/// A float64 `(n, 3)` array as `3 n` values, row after row.
pub fn flat3(a: &PyReadonlyArray2<'_, f64>, what: &str) -> Result<Vec<f64>, Error> {
    Ok(rows3(a, what)?.into_iter().flatten().collect())
}

/// A rotation given as 3 rows of 3 (row-major).
pub fn rotation(r: &[Vec<f64>]) -> Result<[f64; 9], Error> {
    if r.len() != 3 || r.iter().any(|row| row.len() != 3) {
        return Err(Error::Input("rotation must be a (3, 3) matrix (3 rows of 3 numbers)".into()));
    }
    Ok(std::array::from_fn(|i| r[i / 3][i % 3]))
}

pub fn vec3(v: &[f64], what: &str) -> Result<[f64; 3], Error> {
    if v.len() != 3 {
        return Err(Error::Input(format!("{what} must have 3 components, got {}", v.len())));
    }
    Ok([v[0], v[1], v[2]])
}

/// Non-negative indices (an int64 `(k,)` array) as `usize`; `negative(i)` says what is
/// wrong with a negative one.
pub fn indices(a: &PyReadonlyArray1<'_, i64>, negative: impl Fn(i64) -> String) -> Result<Vec<usize>, Error> {
    a.as_array().iter().map(|&i| usize::try_from(i).map_err(|_| Error::Input(negative(i)))).collect()
}

/// Rows of `N` values as a `(n, N)` array.
pub fn rows_to_array2<'py, T: numpy::Element + Copy, const N: usize>(py: Python<'py>, rows: &[[T; N]]) -> Bound<'py, PyArray2<T>> {
    let flat: Vec<T> = rows.iter().flatten().copied().collect();
    Array2::from_shape_vec((rows.len(), N), flat).expect("n rows of N values").into_pyarray(py)
}

/// `3 n` values as a float64 `(n, 3)` array.
pub fn flat_to_array2<'py>(py: Python<'py>, flat: &[f64]) -> Bound<'py, PyArray2<f64>> {
    Array2::from_shape_vec((flat.len() / 3, 3), flat.to_vec()).expect("3 values per row").into_pyarray(py)
}

/// A subset of "xyz" (any case) as an axis mask.
pub fn axes(axes: &str) -> Result<[bool; 3], Error> {
    let mut out = [false; 3];
    for ch in axes.chars() {
        match ch {
            'x' | 'X' => out[0] = true,
            'y' | 'Y' => out[1] = true,
            'z' | 'Z' => out[2] = true,
            _ => {
                return Err(Error::Input(format!(
                    "axes must be letters among 'xyz', got {axes:?}: pass the axes to hold as one string, such as \"xyz\" (all three, the default), \"z\" or \"xy\""
                )))
            }
        }
    }
    if out == [false; 3] {
        return Err(Error::Input("axes must name at least one of 'x', 'y', 'z', got an empty string: pass \"xyz\" to hold all three (the default)".into()));
    }
    Ok(out)
}

pub fn law(s: &str) -> Result<core::Law, Error> {
    core::Law::parse(s).ok_or_else(|| Error::Input(format!("unknown law {s:?}: use one of {:?}", core::Law::NAMES)))
}

pub fn basis(s: &str) -> Result<core::Basis, Error> {
    core::Basis::parse(s).ok_or_else(|| Error::Input(format!("unknown basis {s:?}: use one of {:?}", core::Basis::NAMES)))
}

pub fn tangent_preconditioner(s: &str) -> Result<core::TangentPreconditioner, Error> {
    core::TangentPreconditioner::parse(s)
        .ok_or_else(|| Error::Input(format!("unknown tangent_preconditioner {s:?}: use one of {:?}", core::TangentPreconditioner::NAMES)))
}

// ---- meshes: any array-like, through numpy ----

/// `numpy.asarray(obj)`, with `on_error` describing a failure (ragged lists and the like).
fn asarray<'py>(obj: &Bound<'py, PyAny>, on_error: impl FnOnce(String) -> String) -> PyResult<Bound<'py, PyUntypedArray>> {
    let py = obj.py();
    let a = py.import("numpy")?.call_method1("asarray", (obj,)).map_err(|e| Error::Input(on_error(e.value(py).to_string())))?;
    // An empty list has shape (0,): as (0, 3), so that it reaches the mesh checks.
    let a = if a.cast::<PyUntypedArray>()?.len() == 0 && a.cast::<PyUntypedArray>()?.ndim() < 2 { a.call_method1("reshape", (0, 3))? } else { a };
    Ok(a.cast_into::<PyUntypedArray>()?)
}

fn kind(a: &Bound<'_, PyUntypedArray>) -> char {
    a.dtype().kind() as char
}

/// Surface mesh arguments: any array-like (lists, other float or integer dtypes) as
/// `(vertices (n, 3), triangles (m, 3))`; `InputError` naming the problem for anything
/// else (strings, ragged lists, wrong shapes, non-integer indices).
#[allow(clippy::type_complexity)]
pub fn mesh_arrays(vertices: &Bound<'_, PyAny>, triangles: &Bound<'_, PyAny>) -> PyResult<(Vec<[f64; 3]>, Vec<[i64; 3]>)> {
    let v = asarray(vertices, |e| format!("vertices must be an (n, 3) array of numbers ({e}): pass a float array of shape (n, 3)"))?;
    if !"fiub".contains(kind(&v)) {
        return Err(Error::Input(format!("vertices must be numbers, got dtype {}: pass a float array of shape (n, 3)", v.dtype())).into());
    }
    if v.ndim() != 2 || v.shape()[1] != 3 {
        return Err(Error::Input(format!("vertices must have shape (n, 3), got {:?}: pass one row of x, y, z per vertex", v.shape())).into());
    }
    let v: PyReadonlyArray2<'_, f64> = v.call_method1("astype", ("float64",))?.extract()?;
    let verts = rows3(&v, "vertices")?;

    let t = asarray(triangles, |e| format!("triangles must be an (m, 3) array of vertex indices ({e}): pass an integer array of shape (m, 3)"))?;
    match kind(&t) {
        _ if t.len() == 0 => {}
        'f' => {
            let flat: PyReadonlyArray1<'_, f64> = t.call_method1("astype", ("float64",))?.call_method0("ravel")?.extract()?;
            if !flat.as_array().iter().all(|x| x.is_finite() && *x == x.round()) {
                return Err(Error::Input("triangles must be integer vertex indices, got non-integer values: pass an integer array of shape (m, 3)".into()).into());
            }
        }
        'u' => {
            if t.call_method0("max")?.extract::<u64>()? > i64::MAX as u64 {
                return Err(Error::Input("triangle indices do not fit in int64: indices are 0-based into the vertex array".into()).into());
            }
        }
        'i' | 'b' => {}
        _ => return Err(Error::Input(format!("triangles must be integer vertex indices, got dtype {}: pass an integer array of shape (m, 3)", t.dtype())).into()),
    }
    if t.ndim() != 2 || t.shape()[1] != 3 {
        return Err(Error::Input(format!("triangles must have shape (m, 3), got {:?}: pass three vertex indices per triangle (split quads and polygons)", t.shape())).into());
    }
    let t: PyReadonlyArray2<'_, i64> = t.call_method1("astype", ("int64",))?.extract()?;
    let tris = t.as_array().rows().into_iter().map(|r| [r[0], r[1], r[2]]).collect();
    Ok((verts, tris))
}

// ---- cameras: an octoflex.rendering.Camera or a dict with its fields ----

const CAMERA_KEYS: [&str; 7] = ["position", "look_at", "forward", "up", "fov_y_degrees", "height_px", "width_px"];

fn camera_vec3(v: &Bound<'_, PyAny>, what: &str) -> Result<[f64; 3], Error> {
    let bad = || Error::Input(format!("camera {what} must be 3 numbers, got {}", v.repr().map(|r| r.to_string()).unwrap_or_default()));
    if v.is_instance_of::<pyo3::types::PyString>() {
        return Err(bad());
    }
    let xs: Vec<f64> = v.extract().map_err(|_| bad())?;
    <[f64; 3]>::try_from(xs).map_err(|_| bad())
}

fn camera_number(v: &Bound<'_, PyAny>) -> Result<f64, Error> {
    v.extract::<f64>().map_err(|e| Error::Input(format!("camera fov_y_degrees, height_px and width_px must be numbers: {e}")))
}

/// A camera from an `octoflex.rendering.Camera` (any object with its fields) or a dict
/// with the same keys: `position`, exactly one of `look_at` (a point) and `forward`
/// (a direction), `up` (default +z), `fov_y_degrees` (45), `height_px` (720),
/// `width_px` (the height). Values (NaN, field of view, image size) are checked by the
/// core.
pub fn camera(obj: &Bound<'_, PyAny>) -> PyResult<core::Camera> {
    let field = |name: &str| -> PyResult<Option<Bound<'_, PyAny>>> {
        let v = match obj.cast::<PyDict>() {
            Ok(d) => d.get_item(name)?,
            Err(_) => Some(obj.getattr(name)?),
        };
        Ok(v.filter(|v| !v.is_none()))
    };
    if let Ok(d) = obj.cast::<PyDict>() {
        let mut unknown: Vec<String> = d.keys().iter().map(|k| k.str().map(|s| s.to_string())).collect::<PyResult<_>>()?;
        unknown.retain(|k| !CAMERA_KEYS.contains(&k.as_str()));
        unknown.sort();
        if !unknown.is_empty() {
            return Err(Error::Input(format!("unknown camera keys {unknown:?}; use position, look_at or forward, up, fov_y_degrees, height_px, width_px")).into());
        }
        if !d.contains("position")? {
            return Err(Error::Input("the camera needs a position".into()).into());
        }
    } else if !CAMERA_KEYS.iter().all(|k| obj.hasattr(*k).unwrap_or(false)) {
        let name = obj.get_type().name().map(|n| n.to_string()).unwrap_or_default();
        return Err(Error::Input(format!("camera must be an octoflex.rendering.Camera or a dict, got {name}")).into());
    }
    let position = camera_vec3(&field("position")?.ok_or_else(|| Error::Input("the camera needs a position".into()))?, "position")?;
    let forward = match (field("look_at")?, field("forward")?) {
        (Some(t), None) => {
            let t = camera_vec3(&t, "look_at")?;
            [t[0] - position[0], t[1] - position[1], t[2] - position[2]]
        }
        (None, Some(f)) => camera_vec3(&f, "forward")?,
        _ => return Err(Error::Input("give exactly one of camera look_at (a point) and forward (a direction)".into()).into()),
    };
    let up = match field("up")? {
        Some(u) => camera_vec3(&u, "up")?,
        None => [0.0, 0.0, 1.0],
    };
    let number = |name: &str, default: f64| -> PyResult<f64> { Ok(field(name)?.map(|v| camera_number(&v)).transpose()?.unwrap_or(default)) };
    let fov_y_degrees = number("fov_y_degrees", 45.0)?;
    let height_px = number("height_px", 720.0)?;
    let width_px = number("width_px", height_px)?;
    Ok(core::Camera { position, forward, up, fov_y_degrees, height_px, width_px })
}
