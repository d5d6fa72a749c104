use super::*;
use crate::fem::corotational::{polar_rotation, to_rows};
use crate::fem::hex8::unit_stiffness;
use crate::body::Body;
use crate::solver::multigrid::{LevelOperators, MultigridParams};
use std::sync::Arc;

/// A half-filled box fixed at one end (and one axis of scattered nodes), its linear
/// multigrid and corotated levels.
fn setup(coarse_max_dofs: usize) -> (Arc<Body>, Multigrid, CorotatedLevels, Vec<Vec<[f64; 9]>>, Vec<Vec<[f32; 9]>>, Vec<[f64; 9]>) {
    let (body, sim) = crate::test_scenes::constrained_half_filled_box();
    let material = *sim.material();
    let (cm, ck) = (1.0, 2e-4);
    let a = sim.system_matrix(cm, ck, 0.0);
    let params = MultigridParams { coarse_max_dofs, ..Default::default() };
    let ops = LevelOperators::new(&body.hierarchy, a, &sim.constraints().fixed, &params);
    let mg = Multigrid::new(ops, params);
    let l = body.max_level();
    let h = body.cell_size(l);
    let fill = &body.octree.levels[l as usize].fill;
    let (lambda, mu) = material.lame();
    let k1 = unit_stiffness(lambda, mu);
    let blocks: CellBlocks = std::array::from_fn(|e| std::array::from_fn(|m| k1[(3 * (e / 8) + m / 3, 3 * (e % 8) + m % 3)]));
    let weights: Vec<f64> = fill.iter().map(|f| f * h).collect();
    let co = CorotatedLevels::new(&mg, &body.hierarchy, &body.octree, &blocks, &weights, fill, ck);
    let a64 = mg.ops.levels.iter().map(|lv| lv.a.vals.clone()).collect();
    let a32 = mg.ops.levels.iter().map(|lv| lv.a32.as_ref().map_or(Vec::new(), |a| a.vals.clone())).collect();
    let inv = mg.ops.levels.last().unwrap().smoother.inv_diag.clone();
    (body, mg, co, a64, a32, inv)
}

fn polar(ms: &mut [[f64; 9]]) {
    for m in ms {
        *m = to_rows(&polar_rotation(&nalgebra::Matrix3::from_row_slice(m)));
    }
}

/// Equal matrices (all bits, −0 apart from 0) are stored once, in order of first
/// appearance; each cell keeps its own.
#[test]
fn distinct_cells_keep_every_cells_bits() {
    let m = |x: f64| -> UpperBlocks { std::array::from_fn(|q| std::array::from_fn(|k| x + (q * 36 + k) as f64)) };
    let mut z = m(0.0);
    z[3][7] = -0.0;
    let mut near = m(1.0);
    near[8][35] = f64::from_bits(near[8][35].to_bits() + 1);
    let cells = vec![m(1.0), m(2.0), m(1.0), z, near, m(0.0), m(2.0)];
    let mut d = DistinctCells::default();
    cells.iter().for_each(|c| d.push(c));
    let (distinct, index) = d.finish();
    assert_eq!(index, vec![0, 1, 0, 2, 3, 4, 1]);
    assert_eq!(distinct.len(), 5);
    for (c, &i) in cells.iter().zip(&index) {
        assert!(c.iter().flatten().zip(distinct[i as usize].iter().flatten()).all(|(a, b)| a.to_bits() == b.to_bits()));
    }
}

/// The two-pass assembly gives the bits of adding the cells' rotated blocks colour by
/// colour (parity of the lattice coordinates) into the initial values, in f64 and in
/// f32, masked cells included.
#[test]
fn rotated_assembly_gives_the_bits_of_the_colour_by_colour_sum() {
    fn check<T: BlockValue + PartialEq + std::fmt::Debug>(body: &Body, lv: &CoarseLevel, l: usize, fixed: &[bool], a: &crate::assembly::BlockSparseMatrix) {
        let (n, n_blocks) = (lv.cell_matrix.len(), a.vals.len());
        let block = |c: usize, p: usize, q: usize| a.block_index(lv.corners[c][p] as usize, lv.corners[c][q] as usize).expect("cell pair in the level pattern") as usize;
        let rot: Vec<[f64; 9]> = (0..n)
            .map(|c| {
                let t = 0.1 + 0.7 * c as f64;
                let m = nalgebra::Matrix3::new(1.0 + t.sin(), 0.3 * t.cos(), 0.2, -0.4 * t.sin(), 1.0, 0.5 * (2.0 * t).cos(), 0.1, -0.3, 0.8 + 0.1 * t.cos());
                to_rows(&polar_rotation(&m))
            })
            .collect();
        let init: Vec<[T; 9]> = (0..n_blocks).map(|e| std::array::from_fn(|m| T::from_f64(((e * 9 + m) as f64 * 0.37).sin()))).collect();
        let mut got = vec![[T::from_f64(0.0); 9]; n_blocks];
        assemble_rotated(lv, &rot, 0.7, fixed, &init, &mut got);
        let mut colours = vec![Vec::new(); 8];
        for (c, &k) in body.octree.levels[l].keys.iter().enumerate() {
            let x = unpack(k);
            colours[((x[0] & 1) | ((x[1] & 1) << 1) | ((x[2] & 1) << 2)) as usize].push(c);
        }
        let mut want = init.clone();
        let mut out = [[T::from_f64(0.0); 9]; 36];
        for &c in colours.iter().flatten() {
            rotated_cell(lv, c, &rot[c], 0.7, fixed, &mut out);
            for (k, &(a, b)) in UPPER.iter().enumerate() {
                let e = block(c, a, b);
                want[e] = std::array::from_fn(|m| want[e][m] + out[k][m]);
                if a != b {
                    let e = block(c, b, a);
                    want[e] = std::array::from_fn(|m| want[e][m] + out[k][3 * (m % 3) + m / 3]);
                }
            }
        }
        assert_eq!(got, want);
    }
    /// The base values without the scratch: the bits of the two-pass assembly with
    /// identity rotations in f64, rounded to f32 or not.
    fn check_base(lv: &CoarseLevel, fixed: &[bool], a: &crate::assembly::BlockSparseMatrix) {
        let init: Vec<[f64; 9]> = (0..a.vals.len()).map(|e| std::array::from_fn(|m| ((e * 9 + m) as f64 * 0.37).sin())).collect();
        let id = vec![[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]; lv.cell_matrix.len()];
        let mut want = init.clone();
        assemble_rotated(lv, &id, -0.7, fixed, &init, &mut want);
        let bits = |v: &[[f64; 9]]| v.iter().flatten().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&base_blocks(lv, 0.7, fixed, &init, |b| b)), bits(&want));
        let want32: Vec<[f32; 9]> = want.iter().map(|b| b.map(|x| x as f32)).collect();
        assert_eq!(base_blocks(lv, 0.7, fixed, &init, |b| b.map(|x| x as f32)), want32);
    }
    let (body, mg, co, _, _, _) = setup(30);
    let mut masked = 0;
    for l in mg.coarsest..mg.ops.levels.len() - 1 {
        let lv = co.levels[l].as_ref().expect("built");
        let level = &mg.ops.levels[l];
        masked += lv.has_fixed.iter().filter(|&&m| m).count();
        check::<f64>(&body, lv, l, &level.fixed, &level.a);
        check::<f32>(&body, lv, l, &level.fixed, &level.a);
        check_base(lv, &level.fixed, &level.a);
    }
    assert!(masked > 0, "the test needs masked cells");
}

/// With every rotation the identity, the corotated levels are the linear Galerkin
/// levels: the condensed cells reproduce the Galerkin products (masks included).
#[test]
fn identity_rotations_give_the_linear_galerkin_levels() {
    for coarse in [30, 1000] {
        let (body, mut mg, co, a64, a32, inv) = setup(coarse);
        assert!(coarse > 100 || mg.coarsest < mg.ops.levels.len() - 2, "the test needs intermediate levels");
        let id = vec![[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]; body.octree.fine_cells()];
        co.corotate(&mut mg, &id, &|_| [0.0; 9], &polar);
        for l in mg.coarsest..mg.ops.levels.len() - 1 {
            let lv = &mg.ops.levels[l];
            let scale = a64[l].iter().flatten().fold(0.0f64, |m, x| m.max(x.abs()));
            let err = match &lv.a32 {
                Some(a) => a.vals.iter().flatten().zip(a32[l].iter().flatten()).map(|(x, y)| (x - y).abs() as f64).fold(0.0, f64::max),
                None => lv.a.vals.iter().flatten().zip(a64[l].iter().flatten()).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max),
            };
            let tol = if lv.a32.is_some() { 1e-6 } else { 1e-12 };
            assert!(err <= tol * scale, "coarse {coarse}, level {l}: {err:e} vs {scale:e}");
        }
        let fine = &mg.ops.levels.last().unwrap().smoother.inv_diag;
        let err = fine.iter().flatten().zip(inv.iter().flatten()).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
        assert!(err <= 1e-12 * inv.iter().flatten().fold(0.0f64, |m, x| m.max(x.abs())));
    }
}

#[test]
fn child_interpolation_is_a_partition_of_unity_and_injects_shared_corners() {
    for o in 0..8u32 {
        let off = [o & 1, (o >> 1) & 1, (o >> 2) & 1];
        let p = child_interpolation(off);
        for a in 0..8 {
            assert!((p[a].iter().sum::<f64>() - 1.0).abs() < 1e-15);
        }
        // The child's corner at its parent's corner `o` copies that corner.
        assert_eq!(p[o as usize][o as usize], 1.0);
    }
}

/// The batched rotation of a cell's 36 blocks gives the bits of rotating and scaling
/// them one by one.
#[test]
fn batched_block_rotation_gives_the_bits_of_one_block_at_a_time() {
    let mut seed = 0x2545_f491_4f6c_dd1du64;
    let mut next = || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    for _ in 0..20 {
        let r = crate::fem::corotational::to_rows(&nalgebra::Rotation3::from_euler_angles(6.0 * next(), 3.0 * next(), 6.0 * next()).into_inner());
        let blocks: [[f64; 9]; 36] = std::array::from_fn(|_| std::array::from_fn(|_| next()));
        let scale = 1.0 + next();
        let want: Vec<[f64; 9]> = blocks.iter().map(|b| rotate_block(&r, b).map(|x| x * scale)).collect();
        let b = to_upper_blocks(&blocks);
        let mut portable = [[0.0; 36]; 9];
        rotate_upper_portable(&r, &b, scale, &mut portable);
        for (k, w) in want.iter().enumerate() {
            for q in 0..9 {
                assert_eq!(portable[q][k].to_bits(), w[q].to_bits());
            }
        }
        assert_eq!(from_upper_blocks(&b), blocks);
    }
}

#[test]
fn rotate_block_is_r_b_rt() {
    let r = crate::fem::corotational::to_rows(&nalgebra::Rotation3::from_euler_angles(0.3, -1.1, 2.0).into_inner());
    let b = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.5];
    let (rm, bm) = (nalgebra::Matrix3::from_row_slice(&r), nalgebra::Matrix3::from_row_slice(&b));
    let want = rm * bm * rm.transpose();
    let got = rotate_block(&r, &b);
    for p in 0..3 {
        for q in 0..3 {
            assert!((got[3 * p + q] - want[(p, q)]).abs() < 1e-13);
        }
    }
}
