//! Bodies from label images: the surface given after the build, and the fill of each label
//! at every level.

use super::{Body, Embedding};
use crate::geometry::lattice::{pack, unpack};
use crate::geometry::mesh::TriMesh;

impl Body {
    /// Replaces the surface shown and pushed (and embeds its vertices in the fine cells): for
    /// bodies from voxels, whose surface (e.g. marching cubes of the labels) is made outside.
    pub fn set_surface(&mut self, surface: TriMesh) {
        self.embedding = Embedding::new(self, &surface.vertices);
        self.surface = surface;
    }
}

/// Fill fraction of label index `label` in every active cell of `level` (aligned with
/// `body.octree.levels[level]`): the mean over the fine cells below, as the total fill.
/// `None` when the body has no label fills or the label or level is out of range.
pub fn label_fill(body: &Body, label: usize, level: u32) -> Option<Vec<f64>> {
    let lf = body.labels.as_ref()?;
    if label >= lf.labels.len() || level > body.max_level() {
        return None;
    }
    let fine = &body.octree.levels[body.max_level() as usize];
    let cells = &body.octree.levels[level as usize];
    let shift = body.max_level() - level;
    let scale = 0.125f64.powi(shift as i32);
    let mut out = vec![0.0; cells.keys.len()];
    for (c, (&key, &total)) in fine.keys.iter().zip(&fine.fill).enumerate() {
        let f: f64 = lf.parts(c, total).iter().filter(|p| p.0 as usize == label).map(|p| p.1).sum();
        if f == 0.0 {
            continue;
        }
        let q = unpack(key);
        let k = pack(q[0] >> shift, q[1] >> shift, q[2] >> shift);
        let idx = cells.keys.binary_search(&k).expect("every fine cell has an active parent");
        out[idx] += f * scale;
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::body::{BodyParams, FillSource};
    use crate::geometry::octree::RootCube;
    use crate::geometry::voxels::VoxelGrid;
    use crate::test_scenes::labelled_blob;

    #[test]
    fn every_label_volume_is_exact_at_every_level_and_alignment() {
        let g = labelled_blob();
        let vv = g.voxel_volume();
        for (level, margin, shift) in [(3, 0.05, 0.0), (5, 0.17, 0.0013), (6, 0.0, 0.0007), (2, 0.5, 0.0)] {
            // Different margins and a root moved off the body's centre: other alignments.
            let (lo, hi) = g.bounds();
            let mut root = RootCube::around(lo, hi, margin);
            root.origin = root.origin.map(|x| x - shift);
            root.size += 2.0 * shift;
            let p = BodyParams { max_level: level, root: Some(root), ..Default::default() };
            let b = Body::new(FillSource::Voxels(g.clone()), &p).unwrap();
            for l in 0..=level {
                let h3 = b.cell_size(l).powi(3);
                let total: f64 = (0..2).map(|li| label_fill(&b, li, l).unwrap().iter().sum::<f64>() * h3).sum();
                assert!((b.fill_volume(l) / g.volume() - 1.0).abs() < 1e-12, "level {l}");
                assert!((total / g.volume() - 1.0).abs() < 1e-12);
                for li in 0..2 {
                    let v = label_fill(&b, li, l).unwrap().iter().sum::<f64>() * h3;
                    assert!((v / (g.counts[li] as f64 * vv) - 1.0).abs() < 1e-12, "label {li} level {l}: {v}");
                }
            }
            let lf = b.labels.as_ref().unwrap();
            assert_eq!(lf.cell_label.len(), b.octree.fine_cells());
            assert!(lf.mixed_cells.len() > 0, "the two labels share cells");
        }
    }

    #[test]
    fn aligned_voxels_fill_whole_cells() {
        // 4^3 voxels of 0.25 on a root of size 1 at level 2: one voxel per cell.
        let index = vec![1u16; 64];
        let g = VoxelGrid::new(index, [4, 4, 4], [0.125; 3], [0.25; 3], vec![1]).unwrap();
        let p = BodyParams { max_level: 2, root: Some(RootCube { origin: [0.0; 3], size: 1.0 }), ..Default::default() };
        let b = Body::new(FillSource::Voxels(g), &p).unwrap();
        assert_eq!(b.octree.fine_cells(), 64);
        assert!(b.octree.levels[2].fill.iter().all(|&f| f == 1.0));
        assert!(b.labels.as_ref().unwrap().mixed_cells.is_empty());
        let mut b = b;
        assert!(b.surface.vertices.is_empty());
        let s = TriMesh::new(vec![[0.1; 3], [0.9, 0.1, 0.1], [0.1, 0.9, 0.1], [0.1, 0.1, 0.9]], &[[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]).unwrap().0;
        b.set_surface(s);
        assert_eq!(b.embedding.points.len(), 4);
    }
}
