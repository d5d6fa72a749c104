//! Matrix-free fine-level operator `y = (a K + b M) x = Σ_c w_c E (x_c)`.
//!
//! Every fine cell is a cube of the same side `h`, so every cell uses the same reference
//! element matrices (see [`crate::fem::hex8`]): `K_c = fill_c h K1` and
//! `M_c = fill_c ρ h³ M1 = fill_c h (ρ h² M1)`. Hence the combined operator of one cell is
//! `w_c E` with one weight `w_c = fill_c h` and one 24×24 matrix `E = a K1 + b ρ h² M1`
//! formed once per application: `K + M` costs exactly what `K` alone costs.
//!
//! The application gathers the 24 values of a cell, multiplies by `E` (batches of cells
//! share the loads of `E`: a small dense matrix–matrix product, vectorised through
//! runtime-selected AVX-512 / AVX2+FMA instantiations of one portable kernel) and adds
//! the 24 results back.
//!
//! **Threads without atomics.** Cells are grouped in cubic tiles of `2^t` cells per axis
//! and the tiles are coloured by the parity of their tile coordinates
//! `(I mod 2, J mod 2, K mod 2)` (8 colours). Two tiles of one colour are at least one
//! tile apart along some axis, so they share no node: the tiles of one colour run in
//! parallel, each writing its nodes of `y` without synchronisation, and the colours run
//! one after the other. With `t = 0` a tile is one cell (plain cell-parity colouring);
//! larger tiles keep consecutive cells of one thread adjacent, so the gathered and
//! scattered nodes stay in L1/L2 instead of sweeping the whole vector once per colour.

use crate::fem::hex8::{unit_mass, unit_stiffness};
use crate::fem::Material;
use crate::geometry::lattice::unpack;
use crate::geometry::octree::Body;
use rayon::prelude::*;

/// A 24×24 matrix stored by columns (`m[j][i]` = row `i`, column `j`).
type Mat24 = [[f64; 24]; 24];

/// Which instantiation of the cell kernel runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MatrixFreeKernel {
    /// Whatever the compile-time target allows (SSE2 on generic x86-64), no FMA.
    Portable,
    /// AVX2 + FMA (x86-64 only).
    Avx2,
    /// AVX-512F (x86-64 only).
    Avx512,
}

impl MatrixFreeKernel {
    /// The best kernel this CPU runs.
    pub fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            if Self::Avx512.is_supported() {
                return Self::Avx512;
            }
            if Self::Avx2.is_supported() {
                return Self::Avx2;
            }
        }
        Self::Portable
    }

    /// Whether this CPU can run the kernel.
    pub fn is_supported(self) -> bool {
        match self {
            Self::Portable => true,
            #[cfg(target_arch = "x86_64")]
            Self::Avx2 => std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma"),
            #[cfg(target_arch = "x86_64")]
            Self::Avx512 => std::arch::is_x86_feature_detected!("avx512f") && std::arch::is_x86_feature_detected!("fma"),
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Portable => "portable",
            Self::Avx2 => "avx2",
            Self::Avx512 => "avx512",
        }
    }
}

/// Matrix-free `K` and `a K + b M` of the active fine cells of a body.
#[derive(Debug, Clone)]
pub struct MatrixFreeOperator {
    /// Number of nodes (vectors have `3 n` entries).
    n: usize,
    /// `K1` (unit-cube stiffness of the material), by columns.
    k1: Box<Mat24>,
    /// `ρ h² M1`, by columns.
    m1: Box<Mat24>,
    /// Cells in processing order (colour, tile, cell): the 8 nodes times 3 (DOF offsets).
    dofs: Vec<[u32; 8]>,
    /// Weight `fill_c h` of each cell in processing order.
    weights: Vec<f64>,
    /// Cell ranges of the tiles, colour by colour: `tiles[color_ptr[c]..color_ptr[c+1]]`.
    tiles: Vec<(u32, u32)>,
    color_ptr: [usize; 9],
    tile_log2: u32,
    kernel: MatrixFreeKernel,
    /// Body cell index of each cell in processing order (to look up per-cell rotations).
    cell_ids: Vec<u32>,
}

/// Largest tile side tried by [`MatrixFreeOperator::new`] (`2^4 = 16` cells per axis).
pub const MAX_TILE_LOG2: u32 = 4;

/// The thread count [`MatrixFreeOperator::new`] sizes its tiles for, whatever the rayon
/// pool has. The tile size fixes the order in which the cells add into each node (within
/// one tile size that order does not depend on the threads: colours run in sequence and
/// the tiles of one colour share no node), so a fixed count makes every operator
/// application, hence every solve, bit-for-bit the same with any number of threads.
pub const TILE_THREADS: usize = 16;

impl MatrixFreeOperator {
    /// Operator of `body` and `material` with the best kernel of this CPU and automatic
    /// tiles: the largest side `2^t`, `t ≤ MAX_TILE_LOG2`, that still gives every colour
    /// about 4 tiles per thread for [`TILE_THREADS`] threads (at least `t = 1`), so that
    /// the result does not depend on the size of the rayon pool.
    pub fn new(body: &Body, material: &Material) -> Self {
        Self::with_options(body, material, auto_tile_log2(body, TILE_THREADS), MatrixFreeKernel::detect())
    }

    /// Operator with tiles of `2^tile_log2` cells per axis and a given kernel (falls back
    /// to [`MatrixFreeKernel::Portable`] when the CPU lacks the instructions).
    pub fn with_options(body: &Body, material: &Material, tile_log2: u32, kernel: MatrixFreeKernel) -> Self {
        let l = body.max_level();
        let tile_log2 = tile_log2.min(l);
        let h = body.cell_size(l);
        let (lambda, mu) = material.lame();
        let k = unit_stiffness(lambda, mu);
        let m = unit_mass();
        let ms = material.density * h * h;
        let mut k1: Box<Mat24> = Box::new([[0.0; 24]; 24]);
        let mut m1: Box<Mat24> = Box::new([[0.0; 24]; 24]);
        for j in 0..24 {
            for i in 0..24 {
                k1[j][i] = k[(i, j)];
                m1[j][i] = ms * m[(i, j)];
            }
        }
        let cells = &body.octree.levels[l as usize];
        let nodes = body.cell_nodes();
        // Sort key: colour (3 bits), then the tile's lattice key, then the cell's own key
        // (so tiles are contiguous and their cells keep the lattice order).
        let mut order: Vec<(u8, u64, u64, u32)> = cells
            .keys
            .iter()
            .enumerate()
            .map(|(c, &key)| {
                let [i, j, k] = unpack(key);
                let (ti, tj, tk) = (i >> tile_log2, j >> tile_log2, k >> tile_log2);
                let color = ((ti & 1) | ((tj & 1) << 1) | ((tk & 1) << 2)) as u8;
                let tile = crate::geometry::lattice::pack(ti, tj, tk);
                (color, tile, key, c as u32)
            })
            .collect();
        order.par_sort_unstable();
        let mut dofs = Vec::with_capacity(order.len());
        let mut weights = Vec::with_capacity(order.len());
        let mut tiles: Vec<(u32, u32)> = Vec::new();
        let mut color_ptr = [0usize; 9];
        let mut prev: Option<(u8, u64)> = None;
        let cell_ids: Vec<u32> = order.iter().map(|o| o.3).collect();
        for (pos, &(color, tile, _, c)) in order.iter().enumerate() {
            if prev != Some((color, tile)) {
                if let Some(last) = tiles.last_mut() {
                    last.1 = pos as u32;
                }
                tiles.push((pos as u32, 0));
                prev = Some((color, tile));
            }
            color_ptr[color as usize + 1] = tiles.len();
            dofs.push(nodes[c as usize].map(|v| 3 * v));
            weights.push(cells.fill[c as usize] * h);
        }
        if let Some(last) = tiles.last_mut() {
            last.1 = order.len() as u32;
        }
        for c in 1..9 {
            color_ptr[c] = color_ptr[c].max(color_ptr[c - 1]);
        }
        let kernel = if kernel.is_supported() { kernel } else { MatrixFreeKernel::Portable };
        Self { n: body.node_count(), k1, m1, dofs, weights, tiles, color_ptr, tile_log2, kernel, cell_ids }
    }

    /// Number of nodes (`x` and `y` have `3 n` entries).
    pub fn nodes(&self) -> usize {
        self.n
    }

    /// Number of cells.
    pub fn cells(&self) -> usize {
        self.weights.len()
    }

    /// Number of tiles (parallel tasks) of each colour.
    pub fn tiles_per_color(&self) -> [usize; 8] {
        std::array::from_fn(|c| self.color_ptr[c + 1] - self.color_ptr[c])
    }

    pub fn tile_log2(&self) -> u32 {
        self.tile_log2
    }

    pub fn kernel(&self) -> MatrixFreeKernel {
        self.kernel
    }

    /// Bytes held: per cell 8 DOF offsets (32) and a weight (8), the tile ranges and the
    /// two reference matrices.
    pub fn bytes(&self) -> usize {
        self.dofs.len() * 32 + self.weights.len() * 8 + self.tiles.len() * 8 + 2 * 24 * 24 * 8
    }

    /// Floating-point operations of one application by the model `2·24·24` per cell
    /// (the 24×24 product; gather scaling and scatter adds are `+48`, counted too).
    pub fn flops_per_apply(&self) -> f64 {
        self.cells() as f64 * (2.0 * 24.0 * 24.0 + 48.0)
    }

    /// `y = K x` (both of length `3 n`).
    pub fn apply(&self, x: &[f64], y: &mut [f64]) {
        self.apply_combined(1.0, 0.0, x, y);
    }

    /// `y = (a K + b M) x` (both of length `3 n`).
    pub fn apply_combined(&self, a: f64, b: f64, x: &[f64], y: &mut [f64]) {
        self.apply_impl(a, b, None, x, y)
    }

    /// Corotational `y = (a R K Rᵀ + b M) x = Σ_c R_c (w_c E (R_cᵀ x_c))` with one rotation
    /// per body cell (`rotations[c]`, row-major, indexed like [`Body::cell_nodes`]).
    /// `M` commutes with the block rotation (it is `m ⊗ I₃`), so the same `E = a K1 + b ρh² M1`
    /// serves: the cost is the linear one plus two 3×3 products per node of each cell.
    pub fn apply_rotated(&self, a: f64, b: f64, rotations: &[[f64; 9]], x: &[f64], y: &mut [f64]) {
        assert_eq!(rotations.len(), self.cells(), "one rotation per cell");
        self.apply_impl(a, b, Some(rotations), x, y)
    }

    fn apply_impl(&self, a: f64, b: f64, rotations: Option<&[[f64; 9]]>, x: &[f64], y: &mut [f64]) {
        assert_eq!(x.len(), 3 * self.n, "x must have 3 entries per node");
        assert_eq!(y.len(), 3 * self.n, "y must have 3 entries per node");
        let mut e: Box<Mat24> = Box::new([[0.0; 24]; 24]);
        for j in 0..24 {
            for i in 0..24 {
                e[j][i] = a * self.k1[j][i] + b * self.m1[j][i];
            }
        }
        y.par_chunks_mut(1 << 14).for_each(|c| c.fill(0.0));
        let out = SharedMut(y.as_mut_ptr());
        let e: &Mat24 = &e;
        // Tasks of one colour: runs of consecutive tiles, about 4 per thread. The cells of a
        // run are contiguous, so one task streams through them (and prefetches across its
        // tile boundaries); different runs of one colour share no node.
        let tasks = 4 * rayon::current_num_threads();
        for color in 0..8 {
            let tiles = &self.tiles[self.color_ptr[color]..self.color_ptr[color + 1]];
            if tiles.is_empty() {
                continue;
            }
            let per_task = tiles.len().div_ceil(tasks);
            tiles.par_chunks(per_task).for_each(|run| {
                let (s, t) = (run[0].0 as usize, run[run.len() - 1].1 as usize);
                // SAFETY: the tiles of one colour share no node (see the module docs), every
                // DOF offset is < 3 n (offsets of body nodes), and `y` outlives the loop.
                let rot = rotations.map(|r| Rot { ids: &self.cell_ids[s..t], r });
                unsafe { run_tile(self.kernel, e, &self.dofs[s..t], &self.weights[s..t], rot, x, out) };
            });
        }
    }
}

/// Tile choice of [`MatrixFreeOperator::new`] for `threads` threads.
pub fn auto_tile_log2(body: &Body, threads: usize) -> u32 {
    let keys = &body.octree.levels[body.max_level() as usize].keys;
    for t in (2..=MAX_TILE_LOG2).rev() {
        let mut tiles: Vec<u64> = keys
            .iter()
            .map(|&k| {
                let [i, j, k] = unpack(k);
                crate::geometry::lattice::pack(i >> t, j >> t, k >> t)
            })
            .collect();
        tiles.sort_unstable();
        tiles.dedup();
        if tiles.len() >= 8 * 4 * threads {
            return t;
        }
    }
    1
}

/// `y`'s pointer, shared by the threads of one colour (they write disjoint entries).
#[derive(Clone, Copy)]
struct SharedMut(*mut f64);
unsafe impl Send for SharedMut {}
unsafe impl Sync for SharedMut {}

/// Cells ahead whose nodes are prefetched (x86-64 kernels): the nodes of one tile row are
/// contiguous, the rows are not, and the hardware prefetchers miss the row jumps once the
/// vectors outgrow L2.
const PREFETCH_CELLS: usize = 16;

/// # Safety
/// `y.0` must be valid for writes at every `dofs[c][a] + d` (`d < 3`), not written by any
/// other thread meanwhile, every offset + 2 must be < `x.len()`, and the kernel must be
/// supported by this CPU.
unsafe fn run_tile(kernel: MatrixFreeKernel, e: &Mat24, dofs: &[[u32; 8]], w: &[f64], rot: Option<Rot<'_>>, x: &[f64], y: SharedMut) {
    match kernel {
        #[cfg(target_arch = "x86_64")]
        MatrixFreeKernel::Avx512 => x86::tile_avx512(e, dofs, w, rot, x, y),
        #[cfg(target_arch = "x86_64")]
        MatrixFreeKernel::Avx2 => x86::tile_avx2(e, dofs, w, rot, x, y),
        _ => tile_portable(e, dofs, w, rot, x, y),
    }
}

/// Per-cell rotations of a run of cells: `r[ids[k]]` belongs to the run's cell `k`.
#[derive(Clone, Copy)]
struct Rot<'a> {
    ids: &'a [u32],
    r: &'a [[f64; 9]],
}

/// Gathers a cell's values (scaled by `w`), rotated to the cell frame (`Rᵀ x`) if given.
#[inline(always)]
unsafe fn gather_cell(d: &[u32; 8], w: f64, rot: Option<Rot<'_>>, k: usize, x: *const f64, out: &mut [f64; 24]) {
    match rot {
        // Gather and rotation fused, 8 nodes at once (SIMD, bit-identical to the scalar path).
        Some(rot) => super::rotate_simd::gather_rotate_cell(d, w, &rot.r[rot.ids[k] as usize], x, out),
        None => gather(d, w, x, out),
    }
}

/// Rotates a cell's results back (`R y`) if given, then adds them into `y`.
#[inline(always)]
unsafe fn scatter_cell(d: &[u32; 8], yl: &mut [f64; 24], rot: Option<Rot<'_>>, k: usize, y: SharedMut) {
    if let Some(rot) = rot {
        super::rotate_simd::rotate_cell(&rot.r[rot.ids[k] as usize], yl, false);
    }
    scatter(d, yl, y);
}

/// Gathers the 24 values of a cell, scaled by its weight.
#[inline(always)]
unsafe fn gather(d: &[u32; 8], w: f64, x: *const f64, out: &mut [f64; 24]) {
    for a in 0..8 {
        let p = x.add(d[a] as usize);
        out[3 * a] = w * *p;
        out[3 * a + 1] = w * *p.add(1);
        out[3 * a + 2] = w * *p.add(2);
    }
}

/// Adds the 24 values of a cell into `y`.
#[inline(always)]
unsafe fn scatter(d: &[u32; 8], yl: &[f64; 24], y: SharedMut) {
    for a in 0..8 {
        let p = y.0.add(d[a] as usize);
        *p += yl[3 * a];
        *p.add(1) += yl[3 * a + 1];
        *p.add(2) += yl[3 * a + 2];
    }
}

/// Portable kernel: batches of 4 cells, a loop nest the compiler vectorises for the
/// compile-time target (no FMA contraction: Rust does not fuse `a * b + c`).
unsafe fn tile_portable(e: &Mat24, dofs: &[[u32; 8]], w: &[f64], rot: Option<Rot<'_>>, x: &[f64], y: SharedMut) {
    const B: usize = 4;
    let xp = x.as_ptr();
    let mut xl = [[0.0f64; 24]; B];
    let mut c = 0;
    while c < dofs.len() {
        let m = (dofs.len() - c).min(B);
        for b in 0..B {
            // Pad a short last batch with weight 0 (its result is not scattered).
            let (cc, ww) = if b < m { (c + b, w[c + b]) } else { (c, 0.0) };
            gather_cell(&dofs[cc], ww, rot, cc, xp, &mut xl[b]);
        }
        let mut acc = [[0.0f64; 24]; B];
        for j in 0..24 {
            let col = &e[j];
            for b in 0..B {
                let xj = xl[b][j];
                for i in 0..24 {
                    acc[b][i] += col[i] * xj;
                }
            }
        }
        for b in 0..m {
            scatter_cell(&dofs[c + b], &mut acc[b], rot, c + b, y);
        }
        c += m;
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    //! Hand-vectorised kernels: `Y = E X` for a batch of cells as broadcast-FMA column
    //! updates, the accumulators of the whole batch in registers, each column of `E`
    //! loaded once per batch. AVX-512: 3 zmm per cell, 8 cells (24 accumulators of 32
    //! registers); AVX2: 6 ymm per cell, 2 cells (12 of 16).
    use super::{gather_cell, scatter_cell, Mat24, Rot, SharedMut, PREFETCH_CELLS};
    use std::arch::x86_64::*;

    #[inline(always)]
    unsafe fn prefetch_cells(dofs: &[[u32; 8]], from: usize, count: usize, x: *const f64, y: SharedMut) {
        let to = (from + count).min(dofs.len());
        for d in dofs.get(from..to).unwrap_or(&[]) {
            for &o in d {
                _mm_prefetch::<_MM_HINT_T0>(x.add(o as usize) as *const i8);
                _mm_prefetch::<_MM_HINT_T0>(y.0.add(o as usize) as *const i8);
            }
        }
    }

    #[target_feature(enable = "avx512f,fma")]
    pub(super) unsafe fn tile_avx512(e: &Mat24, dofs: &[[u32; 8]], w: &[f64], rot: Option<Rot<'_>>, x: &[f64], y: SharedMut) {
        const B: usize = 8;
        let xp = x.as_ptr();
        let mut xl = [[0.0f64; 24]; B];
        let mut yl = [[0.0f64; 24]; B];
        let mut c = 0;
        while c < dofs.len() {
            let m = (dofs.len() - c).min(B);
            prefetch_cells(dofs, c + PREFETCH_CELLS, B, xp, y);
            for b in 0..B {
                let (cc, ww) = if b < m { (c + b, w[c + b]) } else { (c, 0.0) };
                gather_cell(&dofs[cc], ww, rot, cc, xp, &mut xl[b]);
            }
            let mut acc = [_mm512_setzero_pd(); 3 * B];
            for j in 0..24 {
                let col = e[j].as_ptr();
                let c0 = _mm512_loadu_pd(col);
                let c1 = _mm512_loadu_pd(col.add(8));
                let c2 = _mm512_loadu_pd(col.add(16));
                for b in 0..B {
                    let xb = _mm512_set1_pd(xl[b][j]);
                    acc[3 * b] = _mm512_fmadd_pd(c0, xb, acc[3 * b]);
                    acc[3 * b + 1] = _mm512_fmadd_pd(c1, xb, acc[3 * b + 1]);
                    acc[3 * b + 2] = _mm512_fmadd_pd(c2, xb, acc[3 * b + 2]);
                }
            }
            for b in 0..B {
                let p = yl[b].as_mut_ptr();
                _mm512_storeu_pd(p, acc[3 * b]);
                _mm512_storeu_pd(p.add(8), acc[3 * b + 1]);
                _mm512_storeu_pd(p.add(16), acc[3 * b + 2]);
            }
            for b in 0..m {
                scatter_cell(&dofs[c + b], &mut yl[b], rot, c + b, y);
            }
            c += m;
        }
    }

    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn tile_avx2(e: &Mat24, dofs: &[[u32; 8]], w: &[f64], rot: Option<Rot<'_>>, x: &[f64], y: SharedMut) {
        const B: usize = 2;
        let xp = x.as_ptr();
        let mut xl = [[0.0f64; 24]; B];
        let mut yl = [[0.0f64; 24]; B];
        let mut c = 0;
        while c < dofs.len() {
            let m = (dofs.len() - c).min(B);
            prefetch_cells(dofs, c + PREFETCH_CELLS, B, xp, y);
            for b in 0..B {
                let (cc, ww) = if b < m { (c + b, w[c + b]) } else { (c, 0.0) };
                gather_cell(&dofs[cc], ww, rot, cc, xp, &mut xl[b]);
            }
            let mut acc = [[_mm256_setzero_pd(); 6]; B];
            for j in 0..24 {
                let col = e[j].as_ptr();
                for b in 0..B {
                    let xb = _mm256_set1_pd(xl[b][j]);
                    for r in 0..6 {
                        acc[b][r] = _mm256_fmadd_pd(_mm256_loadu_pd(col.add(4 * r)), xb, acc[b][r]);
                    }
                }
            }
            for b in 0..B {
                for r in 0..6 {
                    _mm256_storeu_pd(yl[b].as_mut_ptr().add(4 * r), acc[b][r]);
                }
            }
            for b in 0..m {
                scatter_cell(&dofs[c + b], &mut yl[b], rot, c + b, y);
            }
            c += m;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::assembly::Operators;
    use crate::geometry::mesh::TriMesh;
    use crate::geometry::octree::{BodyParams, FillSource, RootCube};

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
            for t in [0, 1, 2, 3] {
                let op = MatrixFreeOperator::with_options(body, &mat, t, kernel);
                assert_eq!(op.cells(), body.octree.fine_cells());
                let mut y = vec![f64::NAN; 3 * n];
                op.apply(&x, &mut y);
                let e = rel_err(&y, &want_k);
                assert!(e < 1e-12, "K: kernel {kernel:?} tile {t}: relative error {e}");
                op.apply_combined(a, b, &x, &mut y);
                let e = rel_err(&y, &want_c);
                assert!(e < 1e-12, "aK+bM: kernel {kernel:?} tile {t}: relative error {e}");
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
    fn colours_share_no_node() {
        let body = sphere_body(4);
        let mat = Material::default();
        for t in [0, 2] {
            let op = MatrixFreeOperator::with_options(&body, &mat, t, MatrixFreeKernel::Portable);
            for color in 0..8 {
                let mut owner = vec![u32::MAX; body.node_count()];
                for (ti, &(s, e)) in op.tiles[op.color_ptr[color]..op.color_ptr[color + 1]].iter().enumerate() {
                    for d in &op.dofs[s as usize..e as usize] {
                        for &o in d {
                            let v = (o / 3) as usize;
                            assert!(owner[v] == u32::MAX || owner[v] == ti as u32, "node {v} in two tiles of colour {color}");
                            owner[v] = ti as u32;
                        }
                    }
                }
            }
        }
    }
    #[test]
    fn bit_identical_with_any_thread_count() {
        // Built and applied inside pools of 1, 2 and 3 threads: the same tiles, the same bits.
        let body = sphere_body(5);
        let mat = Material { young: 3e4, poisson: 0.42, density: 1070.0, ..Default::default() };
        let x = test_vector(3 * body.node_count());
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                let op = MatrixFreeOperator::new(&body, &mat);
                let mut y = vec![0.0; x.len()];
                op.apply_combined(0.7, 2.5e3, &x, &mut y);
                (op.tile_log2(), y.iter().map(|v| v.to_bits()).collect::<Vec<u64>>())
            })
        };
        // A body whose tile choice per pool size would differ (the case that was not
        // deterministic before the choice was made for a fixed thread count).
        assert_ne!(auto_tile_log2(&body, 1), auto_tile_log2(&body, 3));
        let one = run(1);
        assert_eq!(one.0, auto_tile_log2(&body, TILE_THREADS));
        for threads in [2, 3] {
            let other = run(threads);
            assert_eq!(one.0, other.0, "tile size depends on the thread count");
            assert!(one.1 == other.1, "{threads} threads: the result differs from 1 thread");
        }
    }
}
