//! Bodies from label images: the voxels are the geometry.
//!
//! Voxel `(i, j, k)` is the box of half-extent `s/2` around its centre
//! `x = o + (i s_x, j s_y, k s_z)` (the image axes along `+x, +y, +z`; the reader flips and
//! permutes an axis-aligned affine into this form). The fill of fine cell `C` for label `L` is
//! exact:
//!
//! ```text
//! fill_{C,L} = Σ_{voxels v of L} |v ∩ C| / |C|,   |v ∩ C| = Π_c |[v_c⁻, v_c⁺] ∩ [C_c⁻, C_c⁺]|
//! ```
//!
//! a product of 1-D interval overlaps. Summed over the cells the overlaps of one voxel
//! telescope to its own volume, so every label's fill volume `Σ_C fill_{C,L} h³` equals its voxel
//! count times the voxel volume (to round-off) at every level and for any octree alignment.
//!
//! The per-label fractions are kept ([`LabelFills`]) for a later material per label: a cell that
//! holds one label stores only that label's index; cells holding several store their parts.

use super::lattice::pack;
use rayon::prelude::*;
use thiserror::Error;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum VoxelError {
    #[error("the label image has {got} values but its dimensions {dims:?} need {need}: pass a 3-D array of shape (nx, ny, nz)")]
    Shape { dims: [usize; 3], got: usize, need: usize },
    #[error("the voxel spacing must be finite and > 0 along every axis, got {spacing:?} (m): fix the image header (pixdim / space directions)")]
    BadSpacing { spacing: [f64; 3] },
    #[error("the image origin must be finite, got {origin:?}: fix the image header (the affine's translation)")]
    BadOrigin { origin: [f64; 3] },
    #[error("voxel index {index} refers to no selected label (there are {labels}): indices are 0 (outside) or 1..={labels}")]
    BadIndex { index: u16, labels: usize },
    #[error("no label is selected: select at least one label of the image")]
    NoLabels,
    #[error("too many labels selected ({0}): at most 65534")]
    TooManyLabels(usize),
    #[error("the selected label {label} has no voxel in the image: select labels that are present")]
    EmptyLabel { label: i64 },
}

/// A label image reduced to the selected labels, with world-aligned axes (see the module docs).
#[derive(Debug, Clone)]
pub struct VoxelGrid {
    /// Label index of every voxel, C order over `(nx, ny, nz)`: `index[(i ny + j) nz + k]`;
    /// 0 = not in the body, `1..=labels.len()` = the selected label `labels[index - 1]`.
    pub index: Vec<u16>,
    pub dims: [usize; 3],
    /// Centre of voxel `(0, 0, 0)` (m).
    pub origin: [f64; 3],
    /// Voxel size along each axis (m), > 0.
    pub spacing: [f64; 3],
    /// Label value of each index `1..`.
    pub labels: Vec<i64>,
    /// Voxels of each selected label.
    pub counts: Vec<u64>,
    /// Index range `[lo, hi)` of the selected voxels along each axis.
    pub extent: [[usize; 2]; 3],
    /// Faces between a selected voxel and an unselected one (or the image border), per axis.
    pub boundary_faces: [u64; 3],
}

impl VoxelGrid {
    /// Validates the grid and counts its voxels (one pass, no allocation beyond the counts).
    pub fn new(index: Vec<u16>, dims: [usize; 3], origin: [f64; 3], spacing: [f64; 3], labels: Vec<i64>) -> Result<Self, VoxelError> {
        let need = dims[0] * dims[1] * dims[2];
        if index.len() != need {
            return Err(VoxelError::Shape { dims, got: index.len(), need });
        }
        if spacing.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
            return Err(VoxelError::BadSpacing { spacing });
        }
        if origin.iter().any(|o| !o.is_finite()) {
            return Err(VoxelError::BadOrigin { origin });
        }
        if labels.is_empty() {
            return Err(VoxelError::NoLabels);
        }
        if labels.len() >= u16::MAX as usize {
            return Err(VoxelError::TooManyLabels(labels.len()));
        }
        let mut counts = vec![0u64; labels.len()];
        let mut extent = [[usize::MAX, 0]; 3];
        let mut faces = [0u64; 3];
        let [nx, ny, nz] = dims;
        for i in 0..nx {
            for j in 0..ny {
                let row = (i * ny + j) * nz;
                for k in 0..nz {
                    let v = index[row + k];
                    if v == 0 {
                        continue;
                    }
                    if v as usize > labels.len() {
                        return Err(VoxelError::BadIndex { index: v, labels: labels.len() });
                    }
                    counts[v as usize - 1] += 1;
                    for (c, x) in [i, j, k].into_iter().enumerate() {
                        extent[c][0] = extent[c][0].min(x);
                        extent[c][1] = extent[c][1].max(x + 1);
                    }
                    // Each face towards an unselected neighbour (or off the image) is boundary.
                    let off = |c: usize, d: isize| -> bool {
                        let mut q = [i as isize, j as isize, k as isize];
                        q[c] += d;
                        if q[c] < 0 || q[c] >= dims[c] as isize {
                            return true;
                        }
                        index[((q[0] as usize) * ny + q[1] as usize) * nz + q[2] as usize] == 0
                    };
                    for (c, f) in faces.iter_mut().enumerate() {
                        *f += off(c, -1) as u64 + off(c, 1) as u64;
                    }
                }
            }
        }
        if let Some(li) = counts.iter().position(|&n| n == 0) {
            return Err(VoxelError::EmptyLabel { label: labels[li] });
        }
        Ok(Self { index, dims, origin, spacing, labels, counts, extent, boundary_faces: faces })
    }

    /// Volume of one voxel (m³).
    pub fn voxel_volume(&self) -> f64 {
        self.spacing[0] * self.spacing[1] * self.spacing[2]
    }

    /// Volume of the selected voxels (m³).
    pub fn volume(&self) -> f64 {
        self.counts.iter().sum::<u64>() as f64 * self.voxel_volume()
    }

    /// Area of the boundary between selected and other voxels (m²).
    pub fn boundary_area(&self) -> f64 {
        let s = self.spacing;
        self.boundary_faces[0] as f64 * s[1] * s[2] + self.boundary_faces[1] as f64 * s[0] * s[2] + self.boundary_faces[2] as f64 * s[0] * s[1]
    }

    /// Whether the selected voxels reach each side of the image, `[x−, x+, y−, y+, z−, z+]`:
    /// the body is cut there (the image shows nothing beyond).
    pub fn touches_border(&self) -> [bool; 6] {
        std::array::from_fn(|s| if s % 2 == 0 { self.extent[s / 2][0] == 0 } else { self.extent[s / 2][1] == self.dims[s / 2] })
    }

    /// Bounding box of the selected voxels' boxes (m).
    pub fn bounds(&self) -> ([f64; 3], [f64; 3]) {
        let lo = std::array::from_fn(|c| self.origin[c] + (self.extent[c][0] as f64 - 0.5) * self.spacing[c]);
        let hi = std::array::from_fn(|c| self.origin[c] + (self.extent[c][1] as f64 - 0.5) * self.spacing[c]);
        (lo, hi)
    }
}

/// Per-label fill fractions of the active fine cells: the labels of a label image, or the
/// regions of a mesh of nested shells ([`crate::geometry::shells`]).
#[derive(Debug, Clone, PartialEq)]
pub struct LabelFills {
    /// Label value of each label index.
    pub labels: Vec<i64>,
    /// Volume of each label's source (m³): its voxel count times the voxel volume, or the
    /// volume its shell encloses less its inner shells'.
    pub volumes: Vec<f64>,
    /// Voxels of each label; empty for regions from shells.
    pub voxels: Vec<u64>,
    /// Volume of one voxel (m³); 0 for regions from shells.
    pub voxel_volume: f64,
    /// Sides of the image the selected voxels reach, `[x−, x+, y−, y+, z−, z+]`.
    pub touches_border: [bool; 6],
    /// Per active fine cell (octree order): the index of its only label, or [`LabelFills::MIXED`].
    pub cell_label: Vec<u16>,
    /// The cells holding several labels, ascending fine-cell indices; their parts are
    /// `mixed_parts[mixed_ptr[m]..mixed_ptr[m + 1]]` as `(label index, fill fraction of the cell)`.
    pub mixed_cells: Vec<u32>,
    pub mixed_ptr: Vec<u32>,
    pub mixed_parts: Vec<(u16, f64)>,
}

impl LabelFills {
    pub const MIXED: u16 = u16::MAX;

    /// `(label index, fill)` of fine cell `cell`, whose total fill is `total`.
    pub fn parts(&self, cell: usize, total: f64) -> Vec<(u16, f64)> {
        let l = self.cell_label[cell];
        if l != Self::MIXED {
            return vec![(l, total)];
        }
        let m = self.mixed_cells.binary_search(&(cell as u32)).expect("a mixed cell is listed");
        self.mixed_parts[self.mixed_ptr[m] as usize..self.mixed_ptr[m + 1] as usize].to_vec()
    }

    /// Whether the labels are regions of a mesh's shells (no voxels).
    pub fn from_shells(&self) -> bool {
        self.voxels.is_empty()
    }

    /// Bytes held.
    pub fn bytes(&self) -> usize {
        self.cell_label.len() * 2 + self.mixed_cells.len() * 4 + self.mixed_ptr.len() * 4 + self.mixed_parts.len() * 16
    }
}

/// 1-D overlaps along one axis: for every cell `m`, the voxels `(i, |v_i ∩ C_m| / h)` it meets.
fn axis_overlaps(origin: f64, spacing: f64, extent: [usize; 2], root: f64, h: f64, n: usize) -> Vec<Vec<(u32, f64)>> {
    let mut cells: Vec<Vec<(u32, f64)>> = vec![Vec::new(); n];
    // Voxel bounds in cell units, relative to the root, so the overlaps telescope.
    let o = (origin - root) / h;
    let s = spacing / h;
    for i in extent[0]..extent[1] {
        let t0 = o + (i as f64 - 0.5) * s;
        let t1 = o + (i as f64 + 0.5) * s;
        let m0 = (t0.floor().max(0.0) as usize).min(n);
        let m1 = (t1.ceil().max(0.0) as usize).min(n);
        for (m, cell) in cells.iter_mut().enumerate().take(m1).skip(m0) {
            let f = t1.min((m + 1) as f64) - t0.max(m as f64);
            if f > 0.0 {
                cell.push((i as u32, f));
            }
        }
    }
    cells
}

/// Exact fill of every fine cell from the voxels: `(key, fill)` sorted by key for the cells
/// whose fill exceeds `threshold`, and their per-label parts (see the module docs).
pub fn voxel_fill(grid: &VoxelGrid, origin: [f64; 3], size: f64, max_level: u32, threshold: f64) -> (Vec<(u64, f64)>, LabelFills) {
    let n = 1usize << max_level;
    let h = size / n as f64;
    let ov: Vec<Vec<Vec<(u32, f64)>>> = (0..3).map(|c| axis_overlaps(grid.origin[c], grid.spacing[c], grid.extent[c], origin[c], h, n)).collect();
    let [_, ny, nz] = grid.dims;
    // One z slab of cells per task; inside it the cells come in key order (y, then x).
    type Slab = (Vec<(u64, f64)>, Vec<u16>, Vec<(usize, Vec<(u16, f64)>)>);
    let slabs: Vec<Slab> = (0..n)
        .into_par_iter()
        .map(|mz| {
            let mut out: Slab = (Vec::new(), Vec::new(), Vec::new());
            if ov[2][mz].is_empty() {
                return out;
            }
            let mut acc: Vec<(u16, f64)> = Vec::new();
            for my in 0..n {
                if ov[1][my].is_empty() {
                    continue;
                }
                for mx in 0..n {
                    if ov[0][mx].is_empty() {
                        continue;
                    }
                    acc.clear();
                    for &(k, fz) in &ov[2][mz] {
                        for &(j, fy) in &ov[1][my] {
                            let fyz = fy * fz;
                            for &(i, fx) in &ov[0][mx] {
                                let v = grid.index[(i as usize * ny + j as usize) * nz + k as usize];
                                if v == 0 {
                                    continue;
                                }
                                let f = fx * fyz;
                                match acc.iter_mut().find(|e| e.0 == v - 1) {
                                    Some(e) => e.1 += f,
                                    None => acc.push((v - 1, f)),
                                }
                            }
                        }
                    }
                    if acc.is_empty() {
                        continue;
                    }
                    let total: f64 = acc.iter().map(|e| e.1).sum();
                    if total <= threshold {
                        continue;
                    }
                    let cell = out.0.len();
                    out.0.push((pack(mx as u32, my as u32, mz as u32), total.min(1.0)));
                    if acc.len() == 1 {
                        out.1.push(acc[0].0);
                    } else {
                        out.1.push(LabelFills::MIXED);
                        acc.sort_unstable_by_key(|e| e.0);
                        out.2.push((cell, acc.clone()));
                    }
                }
            }
            out
        })
        .collect();
    let mut fine = Vec::new();
    let mut fills = LabelFills {
        labels: grid.labels.clone(),
        volumes: grid.counts.iter().map(|&n| n as f64 * grid.voxel_volume()).collect(),
        voxels: grid.counts.clone(),
        voxel_volume: grid.voxel_volume(),
        touches_border: grid.touches_border(),
        cell_label: Vec::new(),
        mixed_cells: Vec::new(),
        mixed_ptr: vec![0],
        mixed_parts: Vec::new(),
    };
    for (cells, labels, mixed) in slabs {
        let base = fine.len();
        for (c, parts) in mixed {
            fills.mixed_cells.push((base + c) as u32);
            fills.mixed_parts.extend(parts);
            fills.mixed_ptr.push(fills.mixed_parts.len() as u32);
        }
        fine.extend(cells);
        fills.cell_label.extend(labels);
    }
    debug_assert!(fine.windows(2).all(|w| w[0].0 < w[1].0), "slabs come in key order");
    (fine, fills)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_grids_are_refused() {
        let e = |r: Result<VoxelGrid, VoxelError>| r.unwrap_err();
        assert!(matches!(e(VoxelGrid::new(vec![1; 5], [2, 2, 2], [0.0; 3], [1.0; 3], vec![1])), VoxelError::Shape { .. }));
        assert!(matches!(e(VoxelGrid::new(vec![1; 8], [2, 2, 2], [0.0; 3], [1.0, 0.0, 1.0], vec![1])), VoxelError::BadSpacing { .. }));
        assert!(matches!(e(VoxelGrid::new(vec![1; 8], [2, 2, 2], [0.0; 3], [1.0, f64::NAN, 1.0], vec![1])), VoxelError::BadSpacing { .. }));
        assert!(matches!(e(VoxelGrid::new(vec![1; 8], [2, 2, 2], [0.0; 3], [-1.0, 1.0, 1.0], vec![1])), VoxelError::BadSpacing { .. }));
        assert!(matches!(e(VoxelGrid::new(vec![2; 8], [2, 2, 2], [0.0; 3], [1.0; 3], vec![1])), VoxelError::BadIndex { .. }));
        assert!(matches!(e(VoxelGrid::new(vec![1; 8], [2, 2, 2], [0.0; 3], [1.0; 3], vec![1, 7])), VoxelError::EmptyLabel { label: 7 }));
        assert!(matches!(e(VoxelGrid::new(vec![0; 8], [2, 2, 2], [0.0; 3], [1.0; 3], vec![])), VoxelError::NoLabels));
    }

    #[test]
    fn boundary_area_and_bounds() {
        let g = VoxelGrid::new(vec![1; 8], [2, 2, 2], [0.0; 3], [1.0, 2.0, 3.0], vec![1]).unwrap();
        // A 2 x 4 x 6 box: area 2 (8 + 12 + 24).
        assert_eq!(g.boundary_area(), 88.0);
        assert_eq!(g.bounds(), ([-0.5, -1.0, -1.5], [1.5, 3.0, 4.5]));
        assert_eq!(g.touches_border(), [true; 6]);
        assert_eq!(crate::test_scenes::labelled_blob().touches_border(), [false, false, false, false, false, false]);
    }
}
