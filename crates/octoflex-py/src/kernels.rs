//! Kernel benchmarks: machine limits and timings of the operator applications, with the
//! bytes and flops each one moves by a simple model (documented on `kernel_benchmark`).

use super::{guard, Body, Material};
use crate::errors::CoreError;
use octoflex_core as core;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::time::Instant;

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
    let (bw, fl) = guard(py, || {
        if !(triad_mib.is_finite() && triad_mib > 0.0) || matmul_n == 0 || repeats == 0 {
            return Err(CoreError::Input(format!("triad_mib must be > 0, matmul_n and repeats >= 1; got {triad_mib}, {matmul_n}, {repeats}")));
        }
        let len = (triad_mib * (1u64 << 20) as f64 / 8.0) as usize;
        Ok(py.detach(|| (core::limits::stream_triad(len, repeats), core::limits::dense_matmul_flops(matmul_n, repeats))))
    })?;
    let d = PyDict::new(py);
    d.set_item("triad_bytes_per_second", bw)?;
    d.set_item("matmul_flops_per_second", fl)?;
    d.set_item("threads", core::limits::threads())?;
    d.set_item("triad_mib", triad_mib)?;
    d.set_item("matmul_n", matmul_n)?;
    d.set_item("matrix_free_kernel", core::MatrixFreeKernel::detect().name())?;
    Ok(d)
}

/// One timed kernel.
struct Timing {
    name: &'static str,
    best: f64,
    median: f64,
    bytes: f64,
    flops: f64,
}

fn time_kernel(repeats: usize, mut f: impl FnMut()) -> (f64, f64) {
    f(); // warm-up (caches, page faults of the output)
    let mut t: Vec<f64> = (0..repeats)
        .map(|_| {
            let t0 = Instant::now();
            f();
            t0.elapsed().as_secs_f64()
        })
        .collect();
    t.sort_by(|a, b| a.total_cmp(b));
    (t[0], t[t.len() / 2])
}

fn rel_diff(a: &[f64], b: &[f64]) -> f64 {
    let d: f64 = a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>().sqrt();
    let n: f64 = b.iter().map(|y| y * y).sum::<f64>().sqrt();
    d / n.max(f64::MIN_POSITIVE)
}

struct Report {
    cells: usize,
    nodes: usize,
    nnz_blocks: usize,
    tile_log2: u32,
    slabs: [usize; 2],
    kernel: &'static str,
    assemble_seconds: f64,
    matrix_free_setup_seconds: f64,
    timings: Vec<Timing>,
    structures: Vec<(String, usize)>,
    diff_k: f64,
    diff_combined: f64,
}

/// Coefficients of the combined benchmark `a K + b M` (an implicit Euler system with
/// `dt = 0.01 s` scaled by the mass: `dt² K + M`).
const COMBINED: (f64, f64) = (1e-4, 1.0);

fn run(body: &core::Body, material: &core::Material, repeats: usize) -> Report {
    let t0 = Instant::now();
    let ops = core::Operators::assemble(body, material);
    let assemble_seconds = t0.elapsed().as_secs_f64();
    let t0 = Instant::now();
    let mf = core::MatrixFreeOperator::new(body, material);
    let matrix_free_setup_seconds = t0.elapsed().as_secs_f64();

    let n = body.node_count();
    let cells = body.octree.fine_cells();
    let k = &ops.stiffness;
    let nnzb = k.cols.len();
    let mut s = 0x2545_f491_4f6c_dd1du64;
    let x: Vec<f64> = (0..3 * n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 11) as f64 / (1u64 << 52) as f64 - 1.0
        })
        .collect();
    let mut y = vec![0.0; 3 * n];
    let mut z = vec![0.0; 3 * n];
    let (a, b) = COMBINED;

    // Agreement of the two paths.
    k.apply(&x, &mut y);
    mf.apply(&x, &mut z);
    let diff_k = rel_diff(&z, &y);
    k.apply_combined(&[(a, &k.vals), (b, &ops.mass)], &x, &mut y);
    mf.apply_combined(a, b, &x, &mut z);
    let diff_combined = rel_diff(&z, &y);

    // Byte and flop models (see the docstring of kernel_benchmark).
    let vec_bytes = 24.0 * n as f64;
    let pattern = (k.row_ptr.len() * 4 + nnzb * 4) as f64;
    let bsr_k_bytes = nnzb as f64 * 72.0 + pattern + 2.0 * vec_bytes;
    let bsr_c_bytes = nnzb as f64 * 144.0 + pattern + 2.0 * vec_bytes;
    let bsr_k_flops = 18.0 * nnzb as f64;
    let bsr_c_flops = 36.0 * nnzb as f64 + 12.0 * n as f64;
    let mf_bytes = (mf.bytes() - 2 * 24 * 24 * 8) as f64 + 3.0 * vec_bytes;
    let mf_flops = mf.flops_per_apply();

    let mut timings = Vec::new();
    let (best, median) = time_kernel(repeats, || k.apply(&x, &mut y));
    timings.push(Timing { name: "bsr_k", best, median, bytes: bsr_k_bytes, flops: bsr_k_flops });
    let (best, median) = time_kernel(repeats, || k.apply_combined(&[(a, &k.vals), (b, &ops.mass)], &x, &mut y));
    timings.push(Timing { name: "bsr_k_plus_m", best, median, bytes: bsr_c_bytes, flops: bsr_c_flops });
    let (best, median) = time_kernel(repeats, || mf.apply(&x, &mut z));
    timings.push(Timing { name: "matrix_free_k", best, median, bytes: mf_bytes, flops: mf_flops });
    let (best, median) = time_kernel(repeats, || mf.apply_combined(a, b, &x, &mut z));
    timings.push(Timing { name: "matrix_free_k_plus_m", best, median, bytes: mf_bytes, flops: mf_flops });
    std::hint::black_box((&y, &z));

    // Memory of every data structure.
    let mut structures: Vec<(String, usize)> = Vec::new();
    for (l, lc) in body.octree.levels.iter().enumerate() {
        structures.push((format!("octree_level_{l}"), lc.keys.len() * 8 + lc.fill.len() * 8));
    }
    let h = &body.hierarchy;
    let sum = |f: &dyn Fn(&core::LevelVertices) -> usize| h.levels.iter().map(f).sum::<usize>();
    structures.push(("hierarchy_vertex_keys".into(), sum(&|l| l.keys.len() * 8)));
    structures.push(("hierarchy_parents".into(), sum(&|l| l.parent_ptr.len() * 4 + l.parent_idx.len() * 4 + l.parent_w.len() * 8)));
    structures.push(("hierarchy_cell_corners".into(), sum(&|l| l.cell_corners.len() * 32)));
    structures.push(("hierarchy_coefficient_maps".into(), sum(&|l| l.coef_of.len() * 4 + l.new_vertices.len() * 4)));
    structures.push(("bsr_pattern".into(), k.row_ptr.len() * 4 + nnzb * 4));
    structures.push(("bsr_k_values".into(), k.vals.len() * 72));
    structures.push(("bsr_m_values".into(), ops.mass.len() * 72));
    structures.push(("cell_scatter_map".into(), ops.cell_blocks.len() * 256));
    structures.push(("dof_vector".into(), 3 * n * 8));
    structures.push(("matrix_free".into(), mf.bytes()));

    Report {
        cells,
        nodes: n,
        nnz_blocks: nnzb,
        tile_log2: mf.tile_log2(),
        slabs: mf.slabs_per_phase(),
        kernel: mf.kernel().name(),
        assemble_seconds,
        matrix_free_setup_seconds,
        timings,
        structures,
        diff_k,
        diff_combined,
    }
}

/// Times the fine-level operator applications of a body and reports the data sizes.
///
/// Kernels (``y = A x`` on ``3 n`` DOFs, each timed ``repeats`` times after a warm-up):
/// ``bsr_k`` (assembled block-CSR ``K``), ``bsr_k_plus_m`` (``a K + b M`` from the two value
/// arrays of one pattern), ``matrix_free_k`` and ``matrix_free_k_plus_m`` (per-cell
/// ``fill h E`` with one shared 24x24 ``E``); ``(a, b) = (1e-4, 1)``.
///
/// Model, bytes per apply (every array read once, the vectors once each, ideal caches):
/// BSR ``K``: ``72 nnzb`` (values) ``+ 4 nnzb + 4 (n+1)`` (pattern) ``+ 24 n`` (x) ``+ 24 n``
/// (y); BSR ``K+M``: the same with ``144 nnzb`` values. Matrix-free: ``40`` per cell (8 u32
/// DOF offsets + one f64 weight) ``+ 16`` per slab ``+ 8`` per cleared run ``+ 24 n`` (x)
/// ``+ 48 n`` (y cleared, then read and written). Flops per apply: BSR ``K`` ``18 nnzb``; BSR ``K+M`` ``36 nnzb + 12 n``;
/// matrix-free ``(2·24·24 + 48)`` per cell (the 24x24 product, the gather scaling and the
/// scatter adds), for ``K`` and ``K+M`` alike.
///
/// Returns a dict: ``cells, nodes, dofs, nnz_blocks, threads, matrix_free_kernel,
/// matrix_free_tile_log2 (column tiles inside a slab), matrix_free_slabs (slabs of the
/// two phases), assemble_seconds, matrix_free_setup_seconds,
/// relative_difference_k, relative_difference_k_plus_m`` (matrix-free vs BSR,
/// relative 2-norm), ``kernels`` (name -> dict ``seconds`` (best), ``median_seconds``,
/// ``bytes``, ``flops``), ``bytes`` (structure -> bytes) and ``bytes_per_cell`` (structure
/// -> bytes per active fine cell). Structures: ``octree_level_<l>`` (keys + fill),
/// ``hierarchy_vertex_keys``, ``hierarchy_parents``, ``hierarchy_cell_corners``,
/// ``hierarchy_coefficient_maps``, ``bsr_pattern``, ``bsr_k_values``, ``bsr_m_values``,
/// ``cell_scatter_map``, ``dof_vector`` (one), ``matrix_free``.
#[pyfunction]
#[pyo3(signature = (body, material, repeats=20))]
fn kernel_benchmark<'py>(py: Python<'py>, body: &Body, material: &Material, repeats: usize) -> PyResult<Bound<'py, PyDict>> {
    let b = body.inner.clone();
    let m = material.inner;
    let r = guard(py, || {
        if repeats == 0 {
            return Err(CoreError::Input("repeats must be >= 1".into()));
        }
        Ok(py.detach(|| run(&b, &m, repeats)))
    })?;
    let d = PyDict::new(py);
    d.set_item("cells", r.cells)?;
    d.set_item("nodes", r.nodes)?;
    d.set_item("dofs", 3 * r.nodes)?;
    d.set_item("nnz_blocks", r.nnz_blocks)?;
    d.set_item("threads", core::limits::threads())?;
    d.set_item("matrix_free_kernel", r.kernel)?;
    d.set_item("matrix_free_tile_log2", r.tile_log2)?;
    d.set_item("matrix_free_slabs", r.slabs.to_vec())?;
    d.set_item("assemble_seconds", r.assemble_seconds)?;
    d.set_item("matrix_free_setup_seconds", r.matrix_free_setup_seconds)?;
    d.set_item("relative_difference_k", r.diff_k)?;
    d.set_item("relative_difference_k_plus_m", r.diff_combined)?;
    let kd = PyDict::new(py);
    for t in &r.timings {
        let e = PyDict::new(py);
        e.set_item("seconds", t.best)?;
        e.set_item("median_seconds", t.median)?;
        e.set_item("bytes", t.bytes)?;
        e.set_item("flops", t.flops)?;
        kd.set_item(t.name, e)?;
    }
    d.set_item("kernels", kd)?;
    let bytes = PyDict::new(py);
    let per = PyDict::new(py);
    for (name, v) in &r.structures {
        bytes.set_item(name, *v)?;
        per.set_item(name, *v as f64 / r.cells as f64)?;
    }
    d.set_item("bytes", bytes)?;
    d.set_item("bytes_per_cell", per)?;
    Ok(d)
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
    x: numpy::PyReadonlyArray2<'_, f64>,
    stiffness: f64,
    mass: f64,
) -> PyResult<(Bound<'py, numpy::PyArray2<f64>>, Bound<'py, numpy::PyArray2<f64>>)> {
    let xs: Vec<f64> = guard(py, || Ok(super::rows3(&x, "x")?.into_iter().flatten().collect()))?;
    let b = body.inner.clone();
    let m = material.inner;
    let (mf, asm) = guard(py, || {
        if xs.len() != 3 * b.node_count() {
            return Err(CoreError::Input(format!("x must have shape ({}, 3)", b.node_count())));
        }
        Ok(py.detach(|| {
            let op = core::MatrixFreeOperator::new(&b, &m);
            let ops = core::Operators::assemble(&b, &m);
            let mut y = vec![0.0; xs.len()];
            let mut z = vec![0.0; xs.len()];
            op.apply_combined(stiffness, mass, &xs, &mut y);
            ops.stiffness.apply_combined(&[(stiffness, &ops.stiffness.vals), (mass, &ops.mass)], &xs, &mut z);
            (y, z)
        }))
    })?;
    Ok((super::flat_to_array2(py, &mf), super::flat_to_array2(py, &asm)))
}

/// Adds this module's functions to `octoflex._core`.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(machine_limits, m)?)?;
    m.add_function(wrap_pyfunction!(kernel_benchmark, m)?)?;
    m.add_function(wrap_pyfunction!(matrix_free_apply, m)?)?;
    Ok(())
}
