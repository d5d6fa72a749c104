use super::*;
use crate::body::Body;
use crate::fem::Material;
use crate::geometry::lattice::unpack;
use crate::assembly::Operators;
use crate::geometry::mesh::TriMesh;
use crate::body::{BodyParams, FillSource};
use crate::geometry::octree::RootCube;

fn sphere_body(level: u32) -> Body {
    let (v, f) = crate::geometry::mesh::uv_sphere(0.4, 48, 24, [0.51, 0.49, 0.5]);
    let (m, rep) = TriMesh::new(v, &f).unwrap();
    Body::new(FillSource::Mesh(m, rep), &BodyParams { max_level: level, ..Default::default() }).unwrap()
}

fn box_body(level: u32) -> Body {
    // A box that does not fill the root cube: partial fills on three faces.
    let p = BodyParams { max_level: level, root: Some(RootCube { origin: [0.0; 3], size: 1.0 }), ..Default::default() };
    Body::new(FillSource::Box { lo: [0.0; 3], hi: [0.93, 0.61, 0.47] }, &p).unwrap()
}

fn test_vector(n: usize) -> Vec<f64> {
    // Deterministic pseudo-random values in [-1, 1].
    let mut s = 0x9e37_79b9_7f4a_7c15u64;
    (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 11) as f64 / (1u64 << 52) as f64 - 1.0
        })
        .collect()
}

fn rel_err(a: &[f64], b: &[f64]) -> f64 {
    let d: f64 = a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>().sqrt();
    let n: f64 = b.iter().map(|y| y * y).sum::<f64>().sqrt();
    d / n
}

/// A liver-like irregular body: a flattened, elongated, lumpy (non-convex) blob.
fn blob_body(level: u32) -> Body {
    let (mut v, f) = crate::geometry::mesh::uv_sphere(1.0, 48, 24, [0.0; 3]);
    for p in &mut v {
        let (x, y, z) = (p[0], p[1], p[2]);
        let theta = y.atan2(x);
        let phi = z.clamp(-1.0, 1.0).acos();
        let r = 1.0 + 0.3 * (3.0 * theta).sin() * (2.0 * phi).cos() + 0.15 * (5.0 * theta + 1.0).cos();
        *p = [0.5 + 0.42 * r * x, 0.5 + 0.23 * r * y + 0.05 * x * x, 0.5 + 0.17 * r * z];
    }
    let (m, rep) = TriMesh::new(v, &f).unwrap();
    Body::new(FillSource::Mesh(m, rep), &BodyParams { max_level: level, ..Default::default() }).unwrap()
}

/// Boxes of 1 to 8 fine cells in the unit root cube.
fn tiny_bodies() -> Vec<Body> {
    let unit = |level: u32, hi: [f64; 3]| {
        let p = BodyParams { max_level: level, root: Some(RootCube { origin: [0.0; 3], size: 1.0 }), ..Default::default() };
        Body::new(FillSource::Box { lo: [0.0; 3], hi }, &p).unwrap()
    };
    vec![
        unit(0, [0.7, 0.9, 0.8]),
        unit(2, [0.5, 0.25, 0.25]),
        unit(2, [0.75, 0.5, 0.2]),
        unit(1, [1.0, 0.9, 0.6]),
        unit(3, [0.125, 0.125, 0.99]),
    ]
}

/// Layouts tried by [`check`]: the default, one slab, few and many slabs, cell tiles,
/// forced parallel and forced sequential paths.
fn layouts(kernel: MatrixFreeKernel) -> Vec<MatrixFreeParams> {
    let mut out = vec![];
    for slabs in [1, 2, 3, 7, DEFAULT_SLABS, 100_000] {
        for column_tile_log2 in [0, 2] {
            for sequential_below_cells in [0, usize::MAX] {
                out.push(MatrixFreeParams { slabs, column_tile_log2, kernel: Some(kernel), sequential_below_cells });
            }
        }
    }
    out
}

fn check(body: &Body) {
    let mat = Material { young: 3e4, poisson: 0.42, density: 1070.0, ..Default::default() };
    let ops = Operators::assemble(body, &mat);
    let n = body.node_count();
    let x = test_vector(3 * n);
    let mut want_k = vec![0.0; 3 * n];
    ops.stiffness.apply(&x, &mut want_k);
    let (a, b) = (0.7, 2.5e3);
    let mut want_c = vec![0.0; 3 * n];
    ops.stiffness.apply_combined(&[(a, &ops.stiffness.vals), (b, &ops.mass)], &x, &mut want_c);
    let mut kernels = vec![MatrixFreeKernel::Portable];
    for k in [MatrixFreeKernel::Avx2, MatrixFreeKernel::Avx512] {
        if k.is_supported() {
            kernels.push(k);
        }
    }
    for kernel in kernels {
        for params in layouts(kernel) {
            let op = MatrixFreeOperator::with_params(body, &mat, &params);
            assert_eq!(op.cells(), body.octree.fine_cells());
            assert_eq!(op.kernel(), kernel);
            // NaN everywhere: a node the zeroing misses shows up.
            let mut y = vec![f64::NAN; 3 * n];
            op.apply(&x, &mut y);
            let e = rel_err(&y, &want_k);
            assert!(e < 1e-12, "K: kernel {kernel:?} {params:?}: relative error {e}");
            y.fill(f64::NAN);
            op.apply_combined(a, b, &x, &mut y);
            let e = rel_err(&y, &want_c);
            assert!(e < 1e-12, "aK+bM: kernel {kernel:?} {params:?}: relative error {e}");
        }
    }
}

#[test]
fn equals_assembled_on_a_box_body() {
    check(&box_body(4));
}

#[test]
fn equals_assembled_on_a_mesh_body() {
    check(&sphere_body(4));
}

#[test]
fn equals_assembled_on_an_irregular_body() {
    check(&blob_body(4));
}

#[test]
fn equals_assembled_on_a_body_flat_along_z() {
    // Fewer than MIN_Z_PLANES planes along z: slabs across y, cleared in many short runs.
    let p = BodyParams { max_level: 4, root: Some(RootCube { origin: [0.0; 3], size: 1.0 }), ..Default::default() };
    let flat = Body::new(FillSource::Box { lo: [0.0; 3], hi: [0.4, 0.9, 0.3] }, &p).unwrap();
    assert_eq!(MatrixFreeOperator::new(&flat, &Material::default()).slab_axis(), 1);
    check(&flat);
    check_layout(&flat, &MatrixFreeParams::default());
}

#[test]
fn equals_assembled_on_tiny_bodies() {
    for (i, body) in tiny_bodies().iter().enumerate() {
        let cells = body.octree.fine_cells();
        assert!((1..=8).contains(&cells), "tiny body {i}: {cells} cells");
        check(body);
    }
}

/// The layout invariants the unsynchronised writes rely on: the slabs of one phase
/// share no node, every DOF is cleared exactly once, by a slab that runs no later than
/// any slab touching it, and within a phase only by the one slab of that phase that
/// touches it.
fn check_layout(body: &Body, params: &MatrixFreeParams) {
    let op = MatrixFreeOperator::with_params(body, &Material::default(), params);
    let nodes = body.node_count();
    let mut cleared_by = vec![usize::MAX; 3 * nodes];
    for (r, slab) in op.slabs.iter().enumerate() {
        for &(a, b) in &op.zero_runs[slab.zero_runs.0 as usize..slab.zero_runs.1 as usize] {
            for d in a..b {
                assert_eq!(cleared_by[d as usize], usize::MAX, "DOF {d} cleared twice");
                cleared_by[d as usize] = r;
            }
        }
    }
    assert!(cleared_by.iter().all(|&r| r != usize::MAX), "a DOF is never cleared");
    let phase_of = |r: usize| usize::from(r >= op.phase_ptr[1]);
    for phase in 0..2 {
        let mut owner = vec![usize::MAX; nodes];
        for r in op.phase_ptr[phase]..op.phase_ptr[phase + 1] {
            let slab = op.slabs[r];
            for d in &op.dofs[slab.cells.0 as usize..slab.cells.1 as usize] {
                for &o in d {
                    let v = (o / 3) as usize;
                    assert!(owner[v] == usize::MAX || owner[v] == r, "node {v} in two slabs of phase {phase}");
                    owner[v] = r;
                    let c = cleared_by[o as usize];
                    assert!(c <= r && (phase_of(c) < phase || c == r), "node {v}: cleared by slab {c}, touched by {r}");
                }
            }
        }
    }
}

#[test]
fn phases_share_no_node_and_every_node_is_cleared_first() {
    let mut bodies = vec![sphere_body(4), box_body(4), blob_body(5)];
    bodies.extend(tiny_bodies());
    for body in &bodies {
        for params in layouts(MatrixFreeKernel::Portable) {
            check_layout(body, &params);
        }
    }
}

#[test]
fn default_layout_balances_the_phases() {
    // Equal-count slabs across z: every phase has several slabs, and a slab holds at most
    // twice the mean cells of its phase unless it is a single cell plane (the finest cut).
    for body in [blob_body(5), box_body(5), sphere_body(5)] {
        let op = MatrixFreeOperator::new(&body, &Material::default());
        assert_eq!(op.slab_axis(), 2);
        let [even, odd] = op.slabs_per_phase();
        assert!(even >= 6 && odd >= 6, "{even} + {odd} slabs");
        let keys = &body.octree.levels[body.max_level() as usize].keys;
        for phase in 0..2 {
            let slabs = &op.slabs[op.phase_ptr[phase]..op.phase_ptr[phase + 1]];
            let mean = slabs.iter().map(|s| (s.cells.1 - s.cells.0) as f64).sum::<f64>() / slabs.len() as f64;
            for s in slabs {
                let planes: std::collections::BTreeSet<u32> =
                    op.cell_ids[s.cells.0 as usize..s.cells.1 as usize].iter().map(|&c| unpack(keys[c as usize])[2]).collect();
                let size = (s.cells.1 - s.cells.0) as f64;
                assert!(size <= 2.0 * mean || planes.len() == 1, "phase {phase}: a slab of {size} cells, {} planes, mean {mean}", planes.len());
            }
        }
    }
    // A body flat along z cuts across its longest axis instead.
    let p = BodyParams { max_level: 5, root: Some(RootCube { origin: [0.0; 3], size: 1.0 }), ..Default::default() };
    let flat = Body::new(FillSource::Box { lo: [0.0; 3], hi: [0.4, 0.9, 0.1] }, &p).unwrap();
    assert_eq!(MatrixFreeOperator::new(&flat, &Material::default()).slab_axis(), 1);
}

/// A line on the terminal even when the test passes: libtest captures `eprintln!` of a
/// passing test (the line would never show), not a write to the stderr handle itself.
fn note(line: &str) {
    use std::io::Write;
    let _ = writeln!(std::io::stderr().lock(), "{line}");
}

/// The CPU's flags as the kernel reports them (Linux), or None where that is unknown.
fn cpu_flags() -> Option<Vec<String>> {
    let info = std::fs::read_to_string("/proc/cpuinfo").ok()?;
    let line = info.lines().find(|l| l.starts_with("flags"))?;
    Some(line.split(':').nth(1)?.split_whitespace().map(str::to_owned).collect())
}

/// Stable Rust has no run-time skip, so the tests of the AVX-512 paths return early on
/// a CPU without it; this test makes that honest: the detection that decides the skip
/// agrees with the CPU's own flags (a detection that failed everywhere would skip those
/// tests everywhere), and where AVX-512 is absent it says on the terminal which checks
/// did not run (OCTOFLEX_REQUIRE_AVX512=1 turns that into a failure, for a machine known
/// to have AVX-512).
#[test]
fn kernel_detection_agrees_with_the_cpu_flags_and_reports_what_did_not_run() {
    let avx512 = MatrixFreeKernel::Avx512.is_supported();
    let avx2 = MatrixFreeKernel::Avx2.is_supported();
    match cpu_flags() {
        Some(flags) => {
            let has = |f: &str| flags.iter().any(|x| x == f);
            assert_eq!(avx512, cfg!(target_arch = "x86_64") && has("avx512f") && has("fma"), "AVX-512 detection disagrees with /proc/cpuinfo");
            assert_eq!(avx2, cfg!(target_arch = "x86_64") && has("avx2") && has("fma"), "AVX2 detection disagrees with /proc/cpuinfo");
        }
        None => note("note: no /proc/cpuinfo; the SIMD kernel detection is not cross-checked"),
    }
    let best = if avx512 { MatrixFreeKernel::Avx512 } else if avx2 { MatrixFreeKernel::Avx2 } else { MatrixFreeKernel::Portable };
    assert_eq!(MatrixFreeKernel::detect(), best);
    #[cfg(target_arch = "x86_64")]
    assert_eq!(crate::assembly::rotate_simd::RotateKernel::available().contains(&crate::assembly::rotate_simd::RotateKernel::Avx512), std::arch::is_x86_feature_detected!("avx512f"));
    if !avx512 {
        assert!(std::env::var_os("OCTOFLEX_REQUIRE_AVX512").is_none(), "OCTOFLEX_REQUIRE_AVX512 is set, but this CPU lacks AVX-512F");
        note("NOT RUN on this CPU (no AVX-512F): rotated_avx512_tile_gives_the_bits_of_the_avx2_tile, and the AVX-512 \
              kernels in the kernel-equality tests of matrix_free, rotate_simd and nonlinear (they test the kernels this CPU has)");
    }
}

/// The AVX-512 tile's component-major rotated path and the AVX2 tile (node-major, the
/// same FMA order per output entry, the same rotation arithmetic) give the same bits
/// for the rotated operator and the corotational force, on several slab layouts. On a
/// CPU without AVX-512 it returns at once; the detection test above says so.
#[test]
fn rotated_avx512_tile_gives_the_bits_of_the_avx2_tile() {
    let kernels = [MatrixFreeKernel::Avx512, MatrixFreeKernel::Avx2];
    if !kernels.iter().all(|k| k.is_supported()) {
        assert!(std::env::var_os("OCTOFLEX_REQUIRE_AVX512").is_none(), "OCTOFLEX_REQUIRE_AVX512 is set, but this CPU lacks AVX-512F or AVX2");
        note("NOT RUN: rotated_avx512_tile_gives_the_bits_of_the_avx2_tile (this CPU lacks AVX-512F or AVX2)");
        return;
    }
    let body = blob_body(4);
    let mat = Material { young: 3e4, poisson: 0.42, density: 1070.0, ..Default::default() };
    let x = test_vector(3 * body.node_count());
    let rotations: Vec<[f64; 9]> = (0..body.octree.fine_cells())
        .map(|c| {
            let q = nalgebra::Rotation3::from_euler_angles(0.3 * c as f64, -0.7 + 0.01 * c as f64, 2.9).into_inner();
            std::array::from_fn(|k| q[(k / 3, k % 3)])
        })
        .collect();
    for slabs in [1, 7, DEFAULT_SLABS] {
        let run = |kernel| {
            let op = MatrixFreeOperator::with_params(&body, &mat, &MatrixFreeParams { slabs, kernel: Some(kernel), ..Default::default() });
            let (mut y, mut f) = (vec![0.0; x.len()], vec![0.0; x.len()]);
            op.apply_rotated(0.7, 2.5e3, &rotations, &x, &mut y);
            op.corotational_force(&rotations, &x, &mut f);
            y.iter().chain(&f).map(|v| v.to_bits()).collect::<Vec<u64>>()
        };
        assert!(run(kernels[0]) == run(kernels[1]), "{slabs} slabs: AVX-512 and AVX2 differ");
    }
}

/// The subset application equals the whole one on the nodes whose cells it was made
/// for (to round-off: the same products per cell, the sums in another order),
/// with every kernel this CPU runs, and leaves the entries off the subset's nodes alone.
#[test]
fn rotated_subset_application_equals_the_whole_one_on_its_inner_nodes() {
    let body = blob_body(4);
    let mat = Material { young: 3e4, poisson: 0.42, density: 1070.0, ..Default::default() };
    let n = body.node_count();
    let x = test_vector(3 * n);
    let cells = body.cell_nodes();
    let rotations: Vec<[f64; 9]> = (0..cells.len())
        .map(|c| {
            let q = nalgebra::Rotation3::from_euler_angles(0.3 * c as f64, -0.7 + 0.01 * c as f64, 2.9).into_inner();
            std::array::from_fn(|k| q[(k / 3, k % 3)])
        })
        .collect();
    // A block of nodes and a few scattered ones: the subset holds every cell of these.
    let inner: Vec<bool> = (0..n).map(|i| i % 97 == 0 || (n / 3..n / 2).contains(&i)).collect();
    let keep = |c: usize| cells[c].iter().any(|&v| inner[v as usize]);
    let mut touched = vec![false; n];
    for (c, nodes) in cells.iter().enumerate() {
        for &v in nodes {
            touched[v as usize] |= keep(c);
        }
    }
    assert!(touched.iter().any(|t| !t), "some nodes off the subset");
    let kernels = [MatrixFreeKernel::Portable, MatrixFreeKernel::Avx2, MatrixFreeKernel::Avx512].into_iter().filter(|k| k.is_supported());
    for (kernel, sequential_below_cells) in kernels.flat_map(|k| [(k, 0), (k, usize::MAX)]) {
        let op = MatrixFreeOperator::with_params(&body, &mat, &MatrixFreeParams { kernel: Some(kernel), sequential_below_cells, ..Default::default() });
        let sub = op.subset_touching(&inner);
        assert_eq!(sub.cells(), (0..cells.len()).filter(|&c| keep(c)).count());
        let mut whole = vec![0.0; 3 * n];
        op.apply_rotated(0.7, 2.5e3, &rotations, &x, &mut whole);
        let mut part = vec![7.0; 3 * n];
        op.apply_rotated_subset(&sub, 0.7, 2.5e3, &rotations, &x, &mut part);
        let scale = whole.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        for i in 0..n {
            for d in 0..3 {
                let (w, p) = (whole[3 * i + d], part[3 * i + d]);
                if inner[i] {
                    assert!((w - p).abs() <= 1e-13 * scale, "{kernel:?}, node {i}: {p} vs {w}");
                } else if !touched[i] {
                    assert_eq!(p, 7.0, "{kernel:?}, node {i} off the subset was written");
                }
            }
        }
    }
}

#[test]
fn bit_identical_with_any_thread_count() {
    // Built and applied inside pools of 1, 2 and 3 threads, on the parallel path and the
    // sequential one, linear and rotated: the same bits.
    let body = blob_body(5);
    let mat = Material { young: 3e4, poisson: 0.42, density: 1070.0, ..Default::default() };
    let x = test_vector(3 * body.node_count());
    let rotations: Vec<[f64; 9]> = (0..body.octree.fine_cells())
        .map(|c| {
            let (s, co) = (0.1 * c as f64).sin_cos();
            [co, -s, 0.0, s, co, 0.0, 0.0, 0.0, 1.0]
        })
        .collect();
    let run = |threads: usize, sequential_below_cells: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let params = MatrixFreeParams { sequential_below_cells, ..Default::default() };
            let op = MatrixFreeOperator::with_params(&body, &mat, &params);
            let mut y = vec![0.0; x.len()];
            op.apply_combined(0.7, 2.5e3, &x, &mut y);
            let mut z = vec![0.0; x.len()];
            op.apply_rotated(0.7, 2.5e3, &rotations, &x, &mut z);
            y.iter().chain(&z).map(|v| v.to_bits()).collect::<Vec<u64>>()
        })
    };
    let one = run(1, 0);
    for (threads, seq) in [(2, 0), (3, 0), (2, usize::MAX), (2, DEFAULT_SEQUENTIAL_CELLS)] {
        assert!(one == run(threads, seq), "{threads} threads (sequential below {seq}): the result differs from 1 thread");
    }
}
