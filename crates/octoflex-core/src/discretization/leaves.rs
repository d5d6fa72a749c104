//! The mechanical leaves: a set of active octree cells at mixed levels that covers every
//! active fine cell exactly once.

use crate::geometry::lattice::{corner_offset, pack, unpack};
use crate::geometry::octree::Octree;
use std::collections::HashMap;

/// One mechanical leaf: an active octree cell (`level`, level-local `key`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Leaf {
    pub level: u32,
    pub key: u64,
}

/// Mechanical leaves, sorted by `(level, key)`, with a lookup per level.
#[derive(Debug, Clone)]
pub struct LeafSet {
    pub max_level: u32,
    pub leaves: Vec<Leaf>,
    index: Vec<HashMap<u64, u32>>,
}

impl LeafSet {
    /// Builds the lookup; `leaves` must cover the active fine cells exactly once.
    pub fn new(max_level: u32, mut leaves: Vec<Leaf>) -> Self {
        leaves.sort_unstable();
        leaves.dedup();
        let mut index = vec![HashMap::new(); max_level as usize + 1];
        for (i, l) in leaves.iter().enumerate() {
            index[l.level as usize].insert(l.key, i as u32);
        }
        Self { max_level, leaves, index }
    }

    /// Every active cell of one level.
    pub fn uniform(octree: &Octree, level: u32) -> Self {
        let level = level.min(octree.max_level);
        let leaves = octree.levels[level as usize].keys.iter().map(|&key| Leaf { level, key }).collect();
        Self::new(octree.max_level, leaves)
    }

    pub fn len(&self) -> usize {
        self.leaves.len()
    }

    pub fn is_empty(&self) -> bool {
        self.leaves.is_empty()
    }

    /// Index of the leaf `(level, key)` if it is one.
    pub fn find(&self, level: u32, key: u64) -> Option<usize> {
        self.index.get(level as usize)?.get(&key).map(|&i| i as usize)
    }

    /// The leaf containing the fine cell `fine_key` (its ancestor or itself).
    pub fn leaf_of_fine_cell(&self, fine_key: u64) -> Option<usize> {
        let c = unpack(fine_key);
        for level in (0..=self.max_level).rev() {
            let s = self.max_level - level;
            if let Some(i) = self.find(level, pack(c[0] >> s, c[1] >> s, c[2] >> s)) {
                return Some(i);
            }
        }
        None
    }

    /// Fine-lattice keys of a leaf's 8 corners (local order `a = ix + 2 iy + 4 iz`).
    pub fn corner_keys(&self, leaf: Leaf) -> [u64; 8] {
        let c = unpack(leaf.key);
        let s = self.max_level - leaf.level;
        std::array::from_fn(|a| {
            let o = corner_offset(a);
            pack((c[0] + o[0]) << s, (c[1] + o[1]) << s, (c[2] + o[2]) << s)
        })
    }

    /// The same set with every leaf finer than `cap` replaced by its ancestor at `cap`.
    pub fn clamped(&self, cap: u32) -> Self {
        let leaves = self
            .leaves
            .iter()
            .map(|l| {
                if l.level <= cap {
                    *l
                } else {
                    let c = unpack(l.key);
                    let s = l.level - cap;
                    Leaf { level: cap, key: pack(c[0] >> s, c[1] >> s, c[2] >> s) }
                }
            })
            .collect();
        Self::new(self.max_level, leaves)
    }

    /// Whether every active fine cell of `octree` lies in exactly one leaf (and every
    /// leaf is an active cell).
    pub fn covers_exactly_once(&self, octree: &Octree) -> bool {
        let nmax = self.max_level;
        if octree.max_level != nmax || self.leaves.iter().any(|l| octree.find(l.level, l.key).is_none()) {
            return false;
        }
        let fine = &octree.levels[nmax as usize].keys;
        let mut covered = 0usize;
        let ok = fine.iter().all(|&k| {
            let c = unpack(k);
            let n = (0..=nmax).filter(|&level| {
                let s = nmax - level;
                self.find(level, pack(c[0] >> s, c[1] >> s, c[2] >> s)).is_some()
            });
            let count = n.count();
            covered += (count == 1) as usize;
            count == 1
        });
        ok && covered == fine.len()
    }

    /// Finest leaf level present.
    pub fn finest_level(&self) -> u32 {
        self.leaves.iter().map(|l| l.level).max().unwrap_or(0)
    }

    /// Coarsest leaf level present.
    pub fn coarsest_level(&self) -> u32 {
        self.leaves.iter().map(|l| l.level).min().unwrap_or(0)
    }

    /// Leaf count per level `0..=max_level`.
    pub fn histogram(&self) -> Vec<usize> {
        let mut h = vec![0; self.max_level as usize + 1];
        for l in &self.leaves {
            h[l.level as usize] += 1;
        }
        h
    }
}

/// Active children (level `l + 1`) of the active cell `(l, key)`.
pub fn active_children(octree: &Octree, level: u32, key: u64) -> Vec<u64> {
    let c = unpack(key);
    (0..8)
        .filter_map(|a| {
            let o = corner_offset(a);
            let k = pack(2 * c[0] + o[0], 2 * c[1] + o[1], 2 * c[2] + o[2]);
            octree.find(level + 1, k).map(|_| k)
        })
        .collect()
}

/// Parent key of a level-local cell key.
pub fn parent_key(key: u64) -> u64 {
    let c = unpack(key);
    pack(c[0] >> 1, c[1] >> 1, c[2] >> 1)
}
