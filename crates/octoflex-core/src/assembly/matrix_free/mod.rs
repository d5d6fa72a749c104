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

mod apply;
mod kernels;
mod layout;
#[cfg(test)]
mod tests;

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

/// Default [`MatrixFreeParams::sequential_below_cells`] (below this one thread beats two
/// fork/joins).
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
