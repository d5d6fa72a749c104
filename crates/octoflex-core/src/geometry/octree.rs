//! The octree of active cells: the root cube and, per level, the sorted keys of the cells
//! that hold material with their fill ratios. Storage is proportional to the active cells,
//! never to `8^Nmax`.

use super::lattice::{pack, unpack};

/// The root cell: an axis-aligned cube.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RootCube {
    /// Minimum corner (m).
    pub origin: [f64; 3],
    /// Side length `H` (m).
    pub size: f64,
}

impl RootCube {
    /// The cube centred on a bounding box, side = largest extent × (1 + margin).
    pub fn around(lo: [f64; 3], hi: [f64; 3], margin: f64) -> Self {
        let ext = (0..3).map(|c| hi[c] - lo[c]).fold(0.0, f64::max);
        let size = ext * (1.0 + margin);
        let mut origin = [0.0; 3];
        for c in 0..3 {
            origin[c] = 0.5 * (lo[c] + hi[c]) - 0.5 * size;
        }
        Self { origin, size }
    }
}

/// Active cells of one level: sorted keys (level-local coordinates) and fill ratios.
#[derive(Debug, Clone, Default)]
pub struct LevelCells {
    pub keys: Vec<u64>,
    pub fill: Vec<f64>,
}

/// Octree of active cells, level 0 (root) to `max_level`.
#[derive(Debug, Clone)]
pub struct Octree {
    pub max_level: u32,
    pub levels: Vec<LevelCells>,
}

impl Octree {
    /// Builds every coarser level from the fine cells; a coarse cell's fill is the mean
    /// of its 8 children's (empty children count 0).
    pub fn from_fine(max_level: u32, fine: Vec<(u64, f64)>) -> Self {
        let mut levels = vec![LevelCells::default(); max_level as usize + 1];
        levels[max_level as usize] = LevelCells { keys: fine.iter().map(|e| e.0).collect(), fill: fine.iter().map(|e| e.1).collect() };
        for l in (0..max_level as usize).rev() {
            let child = &levels[l + 1];
            let mut pairs: Vec<(u64, f64)> = child
                .keys
                .iter()
                .zip(&child.fill)
                .map(|(&k, &f)| {
                    let c = unpack(k);
                    (pack(c[0] >> 1, c[1] >> 1, c[2] >> 1), f / 8.0)
                })
                .collect();
            pairs.sort_unstable_by_key(|e| e.0);
            let mut cells = LevelCells::default();
            for (k, f) in pairs {
                if cells.keys.last() == Some(&k) {
                    *cells.fill.last_mut().unwrap() += f;
                } else {
                    cells.keys.push(k);
                    cells.fill.push(f);
                }
            }
            levels[l] = cells;
        }
        Self { max_level, levels }
    }

    /// Index of a level-`l` cell by its key.
    pub fn find(&self, level: u32, key: u64) -> Option<usize> {
        self.levels[level as usize].keys.binary_search(&key).ok()
    }

    /// Number of active fine cells.
    pub fn fine_cells(&self) -> usize {
        self.levels[self.max_level as usize].keys.len()
    }
}
