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
//! **Threads without atomics, two phases.** The cells are cut into `S` slabs of whole
//! cell planes across one axis (the one with the most planes, `z` on ties), each with about
//! `N / S` cells. Slab `s` touches the node planes `p0_s ..= p1_s + 1` of its cell planes
//! `p0_s ..= p1_s`, so two slabs of one parity, separated by at least one plane of the other
//! parity, share no node: phase 0 runs the even slabs in parallel, each writing its nodes
//! of `y` without synchronisation, then phase 1 runs the odd ones. Two fork/joins per
//! application instead of one per colour of a 3D colouring (8), with the phases balanced
//! by cell count.
//!
//! **Zeroing fused in.** Every node plane `q` gets one owner: the even slab whose node
//! planes hold `q`, if any, else the odd one. Nodes are numbered by their lattice key,
//! which orders them plane by plane along `z`, so an owner's nodes are a few contiguous
//! index runs; each slab clears its runs of `y` just before adding into them. No separate
//! pass over `y`, and no node is read before it is cleared (an owner runs no later than
//! any other slab touching the node).
//!
//! **Determinism.** Inside a slab the cells run in a fixed order: by column tiles of
//! `2^t × 2^t` cells across the two other axes (so consecutive cells share nodes that are
//! still in L1), then by lattice key. Every node receives the contributions of at most
//! one even and one odd slab, even first. That order depends on the body only (the slab
//! count is a constant, not the thread count), so every application is bit-for-bit the
//! same with any number of threads, and with the sequential path that small bodies take
//! (one fork/join costs more than they do).

use crate::fem::hex8::{unit_mass, unit_stiffness};
use crate::fem::Material;
use crate::geometry::lattice::unpack;
use crate::body::Body;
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

/// Layout options of [`MatrixFreeOperator::with_params`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MatrixFreeParams {
    /// Target number of slabs (at most one per cell plane of the slab axis). Default
    /// [`DEFAULT_SLABS`]. Fixes the order of the additions, so it must not depend on the
    /// machine (it does not affect correctness, only that order and the speed).
    pub slabs: usize,
    /// Column tiles inside a slab are `2^column_tile_log2` cells on a side. Default 2.
    pub column_tile_log2: u32,
    /// Kernel; `None` = the best this CPU runs ([`MatrixFreeKernel::detect`]).
    pub kernel: Option<MatrixFreeKernel>,
    /// Bodies with fewer cells run on the calling thread (same result, no fork/join).
    /// Default [`DEFAULT_SEQUENTIAL_CELLS`].
    pub sequential_below_cells: usize,
}

/// Default [`MatrixFreeParams::slabs`]: 16 slabs per phase, so up to 16 threads get work.
pub const DEFAULT_SLABS: usize = 32;

/// Slabs cut across z when the body has at least this many cell planes along z. Across x
/// or y a slab's nodes are scattered over the whole vector in short runs, and the runs of
/// two slabs of one phase share cache lines (false sharing between the threads).
pub const MIN_Z_PLANES: usize = 8;

/// Default [`MatrixFreeParams::sequential_below_cells`] (measured on 2 cores: below this
/// one thread beats two fork/joins).
pub const DEFAULT_SEQUENTIAL_CELLS: usize = 512;

impl Default for MatrixFreeParams {
    fn default() -> Self {
        Self { slabs: DEFAULT_SLABS, column_tile_log2: 2, kernel: None, sequential_below_cells: DEFAULT_SEQUENTIAL_CELLS }
    }
}

/// Cubic cells of one size for [`MatrixFreeOperator::for_cells`]: the cells of one level
/// of a discretization.
#[derive(Debug, Clone, Copy)]
pub struct CellGroup<'a> {
    /// Octree level of the cells.
    pub level: u32,
    /// Level-local lattice keys of the cells (their planes cut the slabs).
    pub keys: &'a [u64],
    /// Corner node indices of each cell.
    pub corners: &'a [[u32; 8]],
    /// Index of each cell among all cells of the discretization (per-cell rotations are
    /// looked up by it); `None`: `0..`.
    pub ids: Option<&'a [u32]>,
    /// Weight `w_c = fill_c h` of each cell (`K_c = w_c K1`, `M_c = w_c ρ h² M1`).
    pub weights: &'a [f64],
    /// Fine-lattice keys of every corner node (the vectors' nodes), sorted.
    pub node_keys: &'a [u64],
    /// Side `h` of the cells (m).
    pub cell_size: f64,
    /// Whether these cells touch every node, so that the application clears `y` itself
    /// (fused into the slabs); otherwise it adds into `y`.
    pub covers_all_nodes: bool,
}

/// One slab: its cells (a range of the processing order) and the runs of `y` it clears.
#[derive(Debug, Clone, Copy)]
struct Slab {
    cells: (u32, u32),
    zero_runs: (u32, u32),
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
    /// Cells in processing order (phase, slab, column tile, cell): the 8 nodes times 3
    /// (DOF offsets).
    dofs: Vec<[u32; 8]>,
    /// Weight `fill_c h` of each cell in processing order.
    weights: Vec<f64>,
    /// Slabs in processing order: `slabs[phase_ptr[p]..phase_ptr[p + 1]]` run in phase `p`.
    slabs: Vec<Slab>,
    phase_ptr: [usize; 3],
    /// DOF ranges `[start, end)` of `y` cleared by the slabs (`Slab::zero_runs` indexes it).
    zero_runs: Vec<(u32, u32)>,
    /// Axis the slabs cut across (0 = x, 1 = y, 2 = z).
    axis: usize,
    column_tile_log2: u32,
    sequential_below_cells: usize,
    kernel: MatrixFreeKernel,
    /// Body cell index of each cell in processing order (to look up per-cell rotations).
    cell_ids: Vec<u32>,
    /// Side `h` of the fine cells (m).
    cell_size: f64,
}

impl MatrixFreeOperator {
    /// Operator of `body` and `material` with the default layout
    /// ([`MatrixFreeParams::default`]) and the best kernel of this CPU.
    pub fn new(body: &Body, material: &Material) -> Self {
        Self::with_params(body, material, &MatrixFreeParams::default())
    }

    /// Operator with a given layout (a kernel the CPU lacks falls back to
    /// [`MatrixFreeKernel::Portable`]).
    pub fn with_params(body: &Body, material: &Material, params: &MatrixFreeParams) -> Self {
        let l = body.max_level();
        let h = body.cell_size(l);
        let cells = &body.octree.levels[l as usize];
        let weights: Vec<f64> = cells.fill.iter().map(|f| f * h).collect();
        let group = CellGroup {
            level: l,
            keys: &cells.keys,
            corners: body.cell_nodes(),
            ids: None,
            weights: &weights,
            node_keys: &body.hierarchy.fine().keys,
            cell_size: h,
            covers_all_nodes: true,
        };
        Self::for_cells(&group, material, params)
    }

    /// The operator of a group of cells of one size (see [`CellGroup`]).
    pub fn for_cells(group: &CellGroup<'_>, material: &Material, params: &MatrixFreeParams) -> Self {
        let l = group.level;
        let h = group.cell_size;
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
        let nodes = group.corners;
        let n = group.node_keys.len();
        let coords: Vec<[u32; 3]> = group.keys.iter().map(|&key| unpack(key)).collect();
        // Slab axis: z, whose slabs own contiguous node ranges (nodes are numbered z-major),
        // unless the body is too flat along z; then the axis with the most cell planes.
        let mut lo = [u32::MAX; 3];
        let mut hi = [0u32; 3];
        for c in &coords {
            for a in 0..3 {
                lo[a] = lo[a].min(c[a]);
                hi[a] = hi[a].max(c[a]);
            }
        }
        let extent = |a: usize| if coords.is_empty() { 0 } else { hi[a] - lo[a] + 1 };
        let axis = if extent(2) as usize >= MIN_Z_PLANES { 2 } else { [2usize, 1, 0].into_iter().max_by_key(|&a| (extent(a), a)).unwrap() };
        let planes = extent(axis) as usize;
        // Slabs of whole planes with about N / S cells each (greedy on the running count).
        let mut per_plane = vec![0usize; planes];
        for c in &coords {
            per_plane[(c[axis] - lo[axis]) as usize] += 1;
        }
        let target = params.slabs.max(1);
        let mut slab_of_plane = vec![0u32; planes];
        let (mut slab, mut running) = (0u32, 0usize);
        for p in 0..planes {
            slab_of_plane[p] = slab;
            running += per_plane[p];
            // Close the slab once the running count reaches its share (not after the last plane).
            if p + 1 < planes && running * target >= (slab as usize + 1) * coords.len() {
                slab += 1;
            }
        }
        let slab_count = if planes == 0 { 0 } else { slab as usize + 1 };
        // Sort key: phase, slab, column tile across the other two axes, lattice key.
        let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
        let t = params.column_tile_log2.min(l);
        let mut order: Vec<(u32, u32, u64, u64, u32)> = coords
            .iter()
            .zip(group.keys)
            .enumerate()
            .map(|(c, (x, &key))| {
                let s = slab_of_plane[(x[axis] - lo[axis]) as usize];
                let column = ((x[v] >> t) as u64) << 32 | (x[u] >> t) as u64;
                (s & 1, s, column, key, c as u32)
            })
            .collect();
        order.par_sort_unstable();
        // Slab processing order: even slabs, then odd ones.
        let mut rank = vec![0usize; slab_count];
        let mut slab_order: Vec<u32> = (0..slab_count as u32).collect();
        slab_order.sort_by_key(|&s| (s & 1, s));
        for (r, &s) in slab_order.iter().enumerate() {
            rank[s as usize] = r;
        }
        let mut slabs = vec![Slab { cells: (0, 0), zero_runs: (0, 0) }; slab_count];
        let mut dofs = Vec::with_capacity(order.len());
        let mut weights = Vec::with_capacity(order.len());
        let mut cell_ids = Vec::with_capacity(order.len());
        for (pos, &(_, s, _, _, c)) in order.iter().enumerate() {
            let r = &mut slabs[rank[s as usize]];
            if r.cells.1 == 0 {
                r.cells.0 = pos as u32;
            }
            r.cells.1 = pos as u32 + 1;
            dofs.push(nodes[c as usize].map(|v| 3 * v));
            weights.push(group.weights[c as usize]);
            cell_ids.push(group.ids.map_or(c, |ids| ids[c as usize]));
        }
        // Owner of each node plane q (cell planes p touch node planes p and p + 1): the even
        // slab whose node planes hold q, else the odd one.
        let mut owner_of_plane = vec![u32::MAX; planes + 1];
        for parity in [1u32, 0] {
            for p in 0..planes {
                let s = slab_of_plane[p];
                if s & 1 == parity {
                    owner_of_plane[p] = s;
                    owner_of_plane[p + 1] = s;
                }
            }
        }
        // Runs of consecutive node indices with one owner, gathered per slab.
        let mut runs_of: Vec<Vec<(u32, u32)>> = vec![Vec::new(); slab_count];
        let node_keys = group.node_keys;
        let mut current: Option<(u32, u32, u32)> = None; // (owner, first node, end node)
        let flush = |run: Option<(u32, u32, u32)>, runs_of: &mut Vec<Vec<(u32, u32)>>| {
            if let Some((o, a, b)) = run {
                runs_of[o as usize].push((3 * a, 3 * b));
            }
        };
        for (i, &key) in node_keys.iter().enumerate().take(n) {
            let q = unpack(key)[axis].saturating_sub(lo[axis]).min(planes as u32) as usize;
            let o = if slab_count == 0 { 0 } else { owner_of_plane[q] };
            let i = i as u32;
            match current {
                Some((co, a, b)) if co == o && b == i => current = Some((co, a, b + 1)),
                _ => {
                    flush(current, &mut runs_of);
                    current = Some((o, i, i + 1));
                }
            }
        }
        if slab_count > 0 {
            flush(current, &mut runs_of);
        }
        if !group.covers_all_nodes {
            // (The caller clears `y`: other cells add into it too.)
            runs_of.iter_mut().for_each(|r| r.clear());
        }
        let mut zero_runs = Vec::new();
        for (r, &s) in slab_order.iter().enumerate() {
            let first = zero_runs.len() as u32;
            zero_runs.extend_from_slice(&runs_of[s as usize]);
            slabs[r].zero_runs = (first, zero_runs.len() as u32);
        }
        let cleared = if slab_count == 0 || !group.covers_all_nodes { 0 } else { 3 * n };
        assert_eq!(zero_runs.iter().map(|r| (r.1 - r.0) as usize).sum::<usize>(), cleared);
        let even = slab_count.div_ceil(2);
        let phase_ptr = [0, even, slab_count];
        let kernel = params.kernel.filter(|k| k.is_supported()).unwrap_or_else(MatrixFreeKernel::detect);
        Self {
            n,
            k1,
            m1,
            dofs,
            weights,
            slabs,
            phase_ptr,
            zero_runs,
            axis,
            column_tile_log2: t,
            sequential_below_cells: params.sequential_below_cells,
            kernel,
            cell_ids,
            cell_size: h,
        }
    }

    /// Entry `(row, col)` of the unit-cube stiffness `K1` of the material (the bits of
    /// [`unit_stiffness`]), without integrating it again.
    pub fn unit_stiffness_entry(&self, row: usize, col: usize) -> f64 {
        self.k1[col][row]
    }

    /// Number of nodes (`x` and `y` have `3 n` entries).
    pub fn nodes(&self) -> usize {
        self.n
    }

    /// Number of cells.
    pub fn cells(&self) -> usize {
        self.weights.len()
    }

    /// Number of slabs of each phase (the parallel tasks).
    pub fn slabs_per_phase(&self) -> [usize; 2] {
        [self.phase_ptr[1] - self.phase_ptr[0], self.phase_ptr[2] - self.phase_ptr[1]]
    }

    /// Axis the slabs cut across (0 = x, 1 = y, 2 = z).
    pub fn slab_axis(&self) -> usize {
        self.axis
    }

    /// Column tiles inside a slab are `2^tile_log2` cells on a side.
    pub fn tile_log2(&self) -> u32 {
        self.column_tile_log2
    }

    pub fn kernel(&self) -> MatrixFreeKernel {
        self.kernel
    }

    /// Bytes held: per cell 8 DOF offsets (32) and a weight (8), per slab its ranges (16),
    /// the runs of `y` it clears (8 each) and the two reference matrices.
    pub fn bytes(&self) -> usize {
        self.dofs.len() * 32 + self.weights.len() * 8 + self.slabs.len() * 16 + self.zero_runs.len() * 8 + 2 * 24 * 24 * 8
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
        self.apply_impl(a, b, None, false, x, y)
    }

    /// Corotational `y = (a R K Rᵀ + b M) x = Σ_c R_c (w_c E (R_cᵀ x_c))` with one rotation
    /// per body cell (`rotations[c]`, row-major, indexed like [`Body::cell_nodes`]).
    /// `M` commutes with the block rotation (it is `m ⊗ I₃`), so the same `E = a K1 + b ρh² M1`
    /// serves: the cost is the linear one plus two 3×3 products per node of each cell.
    pub fn apply_rotated(&self, a: f64, b: f64, rotations: &[[f64; 9]], x: &[f64], y: &mut [f64]) {
        assert!(rotations.len() >= self.cells(), "one rotation per cell of the discretization");
        self.apply_impl(a, b, Some(rotations), false, x, y)
    }

    /// The corotational elastic force at the displacement `u` (length `3 n`) for the cell
    /// rotations `rotations` (as in [`apply_rotated`](Self::apply_rotated)):
    ///
    /// ```text
    /// f = Σ_c w_c R_c K1 (R_cᵀ (X_c + u_c) − X_c),    X_c the cell's rest corners,
    /// ```
    ///
    /// the element force of [`crate::fem::corotational::element_with_rotation`]. `K1`
    /// annihilates translations, so the rest corners are taken relative to the cell's first
    /// corner (`h` times the corner's lattice offset): the cell-frame values are
    /// `R_cᵀ u_c + (R_cᵀ − I) X_c`, formed in the gather, and the rest of the application is
    /// [`apply_rotated`](Self::apply_rotated)'s (the same kernel, no per-cell force array).
    /// Rounding: a rigid motion's force is zero to `ε |K| |u|` (`ε |K| h` for the element
    /// path, which subtracts the first corner's displacement first).
    pub fn corotational_force(&self, rotations: &[[f64; 9]], u: &[f64], f: &mut [f64]) {
        assert!(rotations.len() >= self.cells(), "one rotation per cell of the discretization");
        self.apply_impl(1.0, 0.0, Some(rotations), true, u, f)
    }

    /// The cells with a node `i` where `nodes[i]` (one flag per node), in processing order
    /// and in the operator's slabs: the cells
    /// [`apply_rotated_subset`](Self::apply_rotated_subset) needs for those nodes' rows.
    pub fn subset_touching(&self, nodes: &[bool]) -> CellSubset {
        assert_eq!(nodes.len(), self.n, "one flag per node");
        let keep = |k: usize| self.dofs[k].iter().any(|&o| nodes[o as usize / 3]);
        let mut out = CellSubset::default();
        for phase in 0..2 {
            for slab in &self.slabs[self.phase_ptr[phase]..self.phase_ptr[phase + 1]] {
                let start = out.dofs.len() as u32;
                for k in (slab.cells.0 as usize..slab.cells.1 as usize).filter(|&k| keep(k)) {
                    out.dofs.push(self.dofs[k]);
                    out.weights.push(self.weights[k]);
                    out.cell_ids.push(self.cell_ids[k]);
                }
                if out.dofs.len() as u32 > start {
                    out.slabs.push((start, out.dofs.len() as u32));
                }
            }
            out.phase_ptr[phase + 1] = out.slabs.len();
        }
        out
    }

    /// [`apply_rotated`](Self::apply_rotated) summed over the cells of `cells` only: sets
    /// `y` on their nodes (exact on every node all of whose cells are in the subset, a
    /// partial sum on the others) and leaves the rest of `y` as it was. The same kernel, so
    /// the same products per cell, and the operator's slabs (in parallel above
    /// [`MatrixFreeParams::sequential_below_cells`] cells), so the same order of the sums
    /// with any number of threads.
    pub fn apply_rotated_subset(&self, cells: &CellSubset, a: f64, b: f64, rotations: &[[f64; 9]], x: &[f64], y: &mut [f64]) {
        assert_eq!(x.len(), 3 * self.n, "x must have 3 entries per node");
        assert_eq!(y.len(), 3 * self.n, "y must have 3 entries per node");
        assert!(rotations.len() >= self.cells(), "one rotation per cell of the discretization");
        let (e, e_soa) = self.cell_matrices(a, b, true);
        for d in &cells.dofs {
            for &o in d {
                y[o as usize..o as usize + 3].fill(0.0);
            }
        }
        let out = SharedMut(y.as_mut_ptr());
        let (e, e_soa): (&Mat24, &Mat24) = (&e, &e_soa);
        let run_slab = |&(s, t): &(u32, u32)| {
            let (s, t) = (s as usize, t as usize);
            let rot = Rot { ids: &cells.cell_ids[s..t], r: rotations, rest: None, e_soa };
            // SAFETY: the subset's offsets are the operator's (each + 2 < 3 n = x.len() =
            // y.len()); its slabs of one phase are parts of the operator's, which share no
            // node; `y` outlives the loop; `run_tile` runs only supported kernels.
            unsafe { run_tile(self.kernel, e, &cells.dofs[s..t], &cells.weights[s..t], Some(rot), x, out) }
        };
        self.run_phases(cells.cells(), &cells.slabs, &cells.phase_ptr, run_slab);
    }

    /// Runs `run` on every slab, phase by phase (`slabs[phase_ptr[p]..phase_ptr[p + 1]]`
    /// in phase `p`), the slabs of a phase in parallel, or all on the calling thread below
    /// `sequential_below_cells` cells (`cells`) or in a one-thread pool.
    fn run_phases<S: Sync>(&self, cells: usize, slabs: &[S], phase_ptr: &[usize; 3], run: impl Fn(&S) + Sync) {
        if cells < self.sequential_below_cells || rayon::current_num_threads() == 1 {
            slabs.iter().for_each(run);
            return;
        }
        // One entry into the pool per application (a caller outside the pool, e.g. Python,
        // would otherwise pay a cold injection per phase), then one fork/join per phase.
        rayon::scope(|_| {
            for phase in 0..2 {
                slabs[phase_ptr[phase]..phase_ptr[phase + 1]].par_iter().with_max_len(1).for_each(&run);
            }
        });
    }

    /// `E = a K1 + b ρh² M1` by columns, and (`rotated`) with its rows component-major.
    fn cell_matrices(&self, a: f64, b: f64, rotated: bool) -> (Box<Mat24>, Box<Mat24>) {
        let mut e: Box<Mat24> = Box::new([[0.0; 24]; 24]);
        for j in 0..24 {
            for i in 0..24 {
                e[j][i] = a * self.k1[j][i] + b * self.m1[j][i];
            }
        }
        let mut e_soa: Box<Mat24> = Box::new([[0.0; 24]; 24]);
        if rotated {
            for j in 0..24 {
                for i in 0..24 {
                    e_soa[j][8 * (i % 3) + i / 3] = e[j][i];
                }
            }
        }
        (e, e_soa)
    }

    /// `rest`: add the rest-shape term of [`corotational_force`](Self::corotational_force).
    fn apply_impl(&self, a: f64, b: f64, rotations: Option<&[[f64; 9]]>, rest: bool, x: &[f64], y: &mut [f64]) {
        assert_eq!(x.len(), 3 * self.n, "x must have 3 entries per node");
        assert_eq!(y.len(), 3 * self.n, "y must have 3 entries per node");
        let (e, e_soa) = self.cell_matrices(a, b, rotations.is_some());
        let out = SharedMut(y.as_mut_ptr());
        let (e, e_soa): (&Mat24, &Mat24) = (&e, &e_soa);
        let run_slab = |slab: &Slab| {
            let (s, t) = (slab.cells.0 as usize, slab.cells.1 as usize);
            // SAFETY: the runs are in bounds (they partition 0..3n); the slabs of one phase
            // share no node and clear only nodes no slab of that phase touches but them (see
            // the module docs); every DOF offset is < 3 n; `y` outlives the loop.
            unsafe {
                for &(a, b) in &self.zero_runs[slab.zero_runs.0 as usize..slab.zero_runs.1 as usize] {
                    std::ptr::write_bytes(out.0.add(a as usize), 0, (b - a) as usize);
                }
                let rest = rest.then_some(self.cell_size);
                let rot = rotations.map(|r| Rot { ids: &self.cell_ids[s..t], r, rest, e_soa });
                run_tile(self.kernel, e, &self.dofs[s..t], &self.weights[s..t], rot, x, out);
            }
        };
        self.run_phases(self.cells(), &self.slabs, &self.phase_ptr, run_slab);
    }
}

/// Some of a [`MatrixFreeOperator`]'s cells, in its processing order
/// ([`MatrixFreeOperator::subset_touching`]).
#[derive(Debug, Clone, Default)]
pub struct CellSubset {
    dofs: Vec<[u32; 8]>,
    weights: Vec<f64>,
    cell_ids: Vec<u32>,
    /// The subset's parts of the operator's slabs (ranges of the above), phase by phase:
    /// `slabs[phase_ptr[p]..phase_ptr[p + 1]]` in phase `p`.
    slabs: Vec<(u32, u32)>,
    phase_ptr: [usize; 3],
}

impl CellSubset {
    /// Number of cells.
    pub fn cells(&self) -> usize {
        self.dofs.len()
    }
}

/// `y`'s pointer, shared by the threads of one phase (they write disjoint entries).
#[derive(Clone, Copy)]
struct SharedMut(*mut f64);
unsafe impl Send for SharedMut {}
unsafe impl Sync for SharedMut {}

/// Cells ahead whose nodes are prefetched (x86-64 kernels): the nodes of one column-tile row are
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
/// `rest`: the cell side `h` where the rest-shape term of
/// [`MatrixFreeOperator::corotational_force`] is added.
#[derive(Clone, Copy)]
struct Rot<'a> {
    ids: &'a [u32],
    r: &'a [[f64; 9]],
    rest: Option<f64>,
    /// `E` with its rows in component-major order (row `8c + a` = node-major row
    /// `3a + c`), for the AVX-512 tile's component-major path.
    e_soa: &'a Mat24,
}

/// Gathers a cell's values (scaled by `w`), rotated to the cell frame (`Rᵀ x`) if given,
/// plus `w (Rᵀ − I) X` for the rest corners `X` if asked.
#[inline(always)]
unsafe fn gather_cell(d: &[u32; 8], w: f64, rot: Option<Rot<'_>>, k: usize, x: *const f64, out: &mut [f64; 24]) {
    match rot {
        // Gather and rotation fused, 8 nodes at once (SIMD, bit-identical to the scalar path).
        Some(rot) => {
            let r = &rot.r[rot.ids[k] as usize];
            super::rotate_simd::gather_rotate_cell(d, w, r, x, out);
            if let Some(h) = rot.rest {
                add_rest_term(r, w * h, out);
            }
        }
        None => gather(d, w, x, out),
    }
}

/// `out_a += s ((Rᵀ − I) o_a)` for the corner offsets `o_a ∈ {0, 1}³` (bit `d` of `a` along
/// axis `d`): `Rᵀ o_a` is the sum of the rows of `R` that `a`'s bits select. `out` is
/// node-major (entry `3a + c`), or component-major (`8c + a`) with `SOA`.
#[inline(always)]
fn add_rest_term(r: &[f64; 9], s: f64, out: &mut [f64; 24]) {
    add_rest_term_in::<false>(r, s, out)
}

#[inline(always)]
fn add_rest_term_in<const SOA: bool>(r: &[f64; 9], s: f64, out: &mut [f64; 24]) {
    for a in 1..8 {
        let mut t = [0.0; 3];
        for d in 0..3 {
            if (a >> d) & 1 == 1 {
                t[0] += r[3 * d];
                t[1] += r[3 * d + 1];
                t[2] += r[3 * d + 2];
                t[d] -= 1.0;
            }
        }
        for c in 0..3 {
            out[if SOA { 8 * c + a } else { 3 * a + c }] += s * t[c];
        }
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
    //! registers); AVX2: 6 ymm per cell, 2 cells (12 of 16). The rotated AVX-512 tile keeps
    //! a cell component-major from gather to scatter (`tile8::<true>`): without the 18
    //! permutes per cell (which share ports with the FMAs) the rotated application on the
    //! realtime liver (Nmax 5, 2 threads, best of 200) went from 1.40x to 1.26x the plain one
    //! (0.111 to 0.100 ms).
    use super::{gather, gather_cell, scatter_cell, Mat24, Rot, SharedMut, PREFETCH_CELLS};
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

    /// `E X` for 8 cells: the columns of `E` in node-major order (`j = 3a + c`), each
    /// broadcast-FMA'd into the 3 accumulators of every cell. `SOA`: the cells' values
    /// `xl` and `E`'s rows are component-major (`8c + a`), so is the result.
    #[inline(always)]
    unsafe fn product8<const SOA: bool>(e: &Mat24, xl: &[[f64; 24]; 8]) -> [__m512d; 24] {
        let mut acc = [_mm512_setzero_pd(); 24];
        for j in 0..24 {
            let col = e[j].as_ptr();
            let c0 = _mm512_loadu_pd(col);
            let c1 = _mm512_loadu_pd(col.add(8));
            let c2 = _mm512_loadu_pd(col.add(16));
            let src = if SOA { 8 * (j % 3) + j / 3 } else { j };
            for b in 0..8 {
                let xb = _mm512_set1_pd(xl[b][src]);
                acc[3 * b] = _mm512_fmadd_pd(c0, xb, acc[3 * b]);
                acc[3 * b + 1] = _mm512_fmadd_pd(c1, xb, acc[3 * b + 1]);
                acc[3 * b + 2] = _mm512_fmadd_pd(c2, xb, acc[3 * b + 2]);
            }
        }
        acc
    }

    /// The AVX-512 tile: 8 cells per batch. Rotated (`ROTATED`, `rot` given), a cell stays
    /// component-major from gather to scatter: the gather's rotated values are `[X, Y, Z]`,
    /// the product runs over `E`'s columns in their node-major order (the FMA order of the
    /// node-major tile) with the rows component-major (`rot.e_soa`), so the accumulators are
    /// the 8 nodes' `X, Y, Z` and rotate back without permutes. The same bits as the AVX2
    /// tile (tested).
    #[inline(always)]
    unsafe fn tile8<const ROTATED: bool>(e: &Mat24, dofs: &[[u32; 8]], w: &[f64], rot: Option<Rot<'_>>, x: &[f64], y: SharedMut) {
        use crate::assembly::rotate_simd::soa;
        const B: usize = 8;
        let xp = x.as_ptr();
        let mut xl = [[0.0f64; 24]; B];
        let mut yl = [0.0f64; 24];
        let mut c = 0;
        while c < dofs.len() {
            let m = (dofs.len() - c).min(B);
            prefetch_cells(dofs, c + PREFETCH_CELLS, B, xp, y);
            for b in 0..B {
                let (cc, ww) = if b < m { (c + b, w[c + b]) } else { (c, 0.0) };
                match rot.filter(|_| ROTATED) {
                    Some(rot) => {
                        let r = &rot.r[rot.ids[cc] as usize];
                        soa::gather_rotate(&dofs[cc], ww, r, xp, &mut xl[b]);
                        if let Some(h) = rot.rest {
                            super::add_rest_term_in::<true>(r, ww * h, &mut xl[b]);
                        }
                    }
                    None => gather(&dofs[cc], ww, xp, &mut xl[b]),
                }
            }
            let acc = match rot.filter(|_| ROTATED) {
                Some(rot) => product8::<true>(rot.e_soa, &xl),
                None => product8::<false>(e, &xl),
            };
            for b in 0..m {
                let d = &dofs[c + b];
                let v = match rot.filter(|_| ROTATED) {
                    Some(rot) => soa::rotate(&rot.r[rot.ids[c + b] as usize], acc[3 * b], acc[3 * b + 1], acc[3 * b + 2]),
                    None => [acc[3 * b], acc[3 * b + 1], acc[3 * b + 2]],
                };
                let p = yl.as_mut_ptr();
                _mm512_storeu_pd(p, v[0]);
                _mm512_storeu_pd(p.add(8), v[1]);
                _mm512_storeu_pd(p.add(16), v[2]);
                // Entry (node a, component k) of the cell's result: at 8k + a rotated
                // (component-major), 3a + k otherwise.
                for a in 0..8 {
                    let q = y.0.add(d[a] as usize);
                    for k in 0..3 {
                        *q.add(k) += yl[if ROTATED { 8 * k + a } else { 3 * a + k }];
                    }
                }
            }
            c += m;
        }
    }

    #[target_feature(enable = "avx512f,fma")]
    pub(super) unsafe fn tile_avx512(e: &Mat24, dofs: &[[u32; 8]], w: &[f64], rot: Option<Rot<'_>>, x: &[f64], y: SharedMut) {
        match rot {
            Some(_) => tile8::<true>(e, dofs, w, rot, x, y),
            None => tile8::<false>(e, dofs, w, rot, x, y),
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
}
