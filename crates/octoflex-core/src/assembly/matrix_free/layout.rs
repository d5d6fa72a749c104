//! Construction of a [`MatrixFreeOperator`]: the slab layout, the processing order and the
//! runs of `y` each slab clears (see the module docs of [`super`]), and the accessors.

use super::{CellGroup, Mat24, MatrixFreeKernel, MatrixFreeOperator, MatrixFreeParams, Slab, MIN_Z_PLANES};
use crate::body::Body;
use crate::fem::hex8::{unit_mass, unit_stiffness};
use crate::fem::Material;
use crate::geometry::lattice::unpack;
use rayon::prelude::*;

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

}
