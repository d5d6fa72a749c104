//! Module-level functions: the hierarchical map, Algorithm 1, machine limits and kernel
//! timings, and the panic check.

use crate::body::Body;
use crate::conversion::{flat3, flat_to_array2};
use crate::errors::{guard, Error};
use crate::info;
use crate::material::Material;
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray2, PyReadonlyArray2};
use octoflex_core as core;
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// Dense hierarchical `(K_h, M_h)` by the paper's Algorithm 1 (small bodies only).
#[pyfunction]
#[pyo3(signature = (body, material, max_coefficients=2000))]
#[allow(clippy::type_complexity)]
fn algorithm1_matrices<'py>(py: Python<'py>, body: &Body, material: &Material, max_coefficients: usize) -> PyResult<(Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>)> {
    let (b, m) = (body.inner.clone(), material.inner);
    let r = py.detach(|| guard(|| Ok(core::algorithm1::hierarchical_matrices(&b, &m, max_coefficients))))?;
    let Some((k, m)) = r else {
        let n = body.inner.hierarchy.n_coefficients;
        return Err(Error::Input(format!("Algorithm 1 is a dense reference for small bodies: this one has {n} coefficients (> max_coefficients={max_coefficients})")).into());
    };
    let n = k.nrows();
    let (k, m) = (Array2::from_shape_fn((n, n), |(i, j)| k[(i, j)]), Array2::from_shape_fn((n, n), |(i, j)| m[(i, j)]));
    Ok((k.into_pyarray(py), m.into_pyarray(py)))
}

/// Applies the hierarchical map: fine nodal values `S d` from coefficients `d` (c, 3).
#[pyfunction]
fn hierarchical_to_nodal<'py>(py: Python<'py>, body: &Body, coefficients: PyReadonlyArray2<'_, f64>) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let h = &body.inner.hierarchy;
    let c = flat3(&coefficients, "coefficients")?;
    if c.len() != 3 * h.n_coefficients {
        return Err(Error::Input(format!("coefficients must have shape ({}, 3)", h.n_coefficients)).into());
    }
    let mut out = vec![0.0; 3 * body.inner.node_count()];
    h.apply_s(&c, &mut out, &mut h.scratch());
    Ok(flat_to_array2(py, &out))
}

/// Applies the transpose `Sᵀ g` to fine nodal values `g` (n, 3).
#[pyfunction]
fn nodal_to_hierarchical<'py>(py: Python<'py>, body: &Body, values: PyReadonlyArray2<'_, f64>) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let h = &body.inner.hierarchy;
    let g = flat3(&values, "values")?;
    if g.len() != 3 * body.inner.node_count() {
        return Err(Error::Input(format!("values must have shape ({}, 3)", body.inner.node_count())).into());
    }
    let mut out = vec![0.0; 3 * h.n_coefficients];
    h.apply_st(&g, &mut out, &mut h.scratch());
    Ok(flat_to_array2(py, &out))
}

/// Deliberately panics inside Rust (tests check it arrives as `InternalError`).
#[pyfunction]
fn _provoke_internal_error() -> PyResult<()> {
    Ok(guard(|| -> Result<(), Error> { panic!("deliberate panic for testing") })?)
}

/// Measures the machine limits the kernels are judged against, on all rayon threads.
///
/// Returns a dict: ``triad_bytes_per_second`` (STREAM triad ``a = b + s c`` on three arrays
/// of ``triad_mib`` MiB each, 24 bytes counted per element, best of ``repeats``),
/// ``matmul_flops_per_second`` (faer's dense ``n x n`` f64 product, ``2 n^3`` flops, best of
/// ``repeats``), ``threads``, ``triad_mib``, ``matmul_n``, and ``matrix_free_kernel`` (the
/// SIMD kernel this CPU selects).
#[pyfunction]
#[pyo3(signature = (triad_mib=32.0, matmul_n=1024, repeats=10))]
fn machine_limits<'py>(py: Python<'py>, triad_mib: f64, matmul_n: usize, repeats: usize) -> PyResult<Bound<'py, PyDict>> {
    // MiB to doubles: only a positive size converts.
    if !(triad_mib.is_finite() && triad_mib > 0.0) || matmul_n == 0 || repeats == 0 {
        return Err(Error::Input(format!("triad_mib must be > 0, matmul_n and repeats >= 1; got {triad_mib}, {matmul_n}, {repeats}")).into());
    }
    let len = (triad_mib * (1u64 << 20) as f64 / 8.0) as usize;
    let (bw, fl) = py.detach(|| guard(|| Ok((core::limits::stream_triad(len, repeats), core::limits::dense_matmul_flops(matmul_n, repeats)))))?;
    let d = PyDict::new(py);
    d.set_item("triad_bytes_per_second", bw)?;
    d.set_item("matmul_flops_per_second", fl)?;
    d.set_item("threads", core::limits::threads())?;
    d.set_item("triad_mib", triad_mib)?;
    d.set_item("matmul_n", matmul_n)?;
    d.set_item("matrix_free_kernel", core::MatrixFreeKernel::detect().name())?;
    Ok(d)
}

/// Times the fine-level operator applications of a body (`core::limits::operator_kernels`)
/// and reports the sizes they read; `octoflex.bench.kernels` turns them into bytes and
/// flops. Returns a dict: ``cells, nodes, dofs, nnz_blocks, row_ptr_len, threads,
/// matrix_free_kernel, matrix_free_tile_log2, matrix_free_slabs, matrix_free_bytes,
/// matrix_free_flops, combined ((a, b) of the a K + b M kernels), assemble_seconds,
/// matrix_free_setup_seconds, relative_difference_k, relative_difference_k_plus_m``,
/// ``kernels`` (name -> dict ``seconds`` (best), ``median_seconds``) and ``bytes``
/// (structure -> bytes).
#[pyfunction]
#[pyo3(signature = (body, material, repeats=20))]
fn kernel_benchmark<'py>(py: Python<'py>, body: &Body, material: &Material, repeats: usize) -> PyResult<Bound<'py, PyDict>> {
    if repeats == 0 {
        return Err(Error::Input("repeats must be >= 1".into()).into());
    }
    let (b, m) = (body.inner.clone(), material.inner);
    let r = py.detach(|| guard(|| Ok(core::limits::operator_kernels(&b, &m, repeats))))?;
    info::kernel_report(py, &r)
}

/// Applies the matrix-free `a K + b M` of a body to nodal values `x` (n, 3) and, for
/// comparison, the assembled block-sparse one. Returns `(matrix_free (n, 3), assembled (n, 3))`.
#[pyfunction]
#[pyo3(signature = (body, material, x, stiffness=1.0, mass=0.0))]
#[allow(clippy::type_complexity)]
fn matrix_free_apply<'py>(
    py: Python<'py>,
    body: &Body,
    material: &Material,
    x: PyReadonlyArray2<'_, f64>,
    stiffness: f64,
    mass: f64,
) -> PyResult<(Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>)> {
    let xs = flat3(&x, "x")?;
    let (b, m) = (body.inner.clone(), material.inner);
    if xs.len() != 3 * b.node_count() {
        return Err(Error::Input(format!("x must have shape ({}, 3)", b.node_count())).into());
    }
    let (mf, asm) = py.detach(|| {
        guard(|| {
            let op = core::MatrixFreeOperator::new(&b, &m);
            let ops = core::Operators::assemble(&b, &m);
            let mut y = vec![0.0; xs.len()];
            let mut z = vec![0.0; xs.len()];
            op.apply_combined(stiffness, mass, &xs, &mut y);
            ops.stiffness.apply_combined(&[(stiffness, &ops.stiffness.vals), (mass, &ops.mass)], &xs, &mut z);
            Ok((y, z))
        })
    })?;
    Ok((flat_to_array2(py, &mf), flat_to_array2(py, &asm)))
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(algorithm1_matrices, m)?)?;
    m.add_function(wrap_pyfunction!(hierarchical_to_nodal, m)?)?;
    m.add_function(wrap_pyfunction!(nodal_to_hierarchical, m)?)?;
    m.add_function(wrap_pyfunction!(_provoke_internal_error, m)?)?;
    m.add_function(wrap_pyfunction!(machine_limits, m)?)?;
    m.add_function(wrap_pyfunction!(kernel_benchmark, m)?)?;
    m.add_function(wrap_pyfunction!(matrix_free_apply, m)?)?;
    Ok(())
}
