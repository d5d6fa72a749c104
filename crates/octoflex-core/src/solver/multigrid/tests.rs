use super::*;

fn random(n: usize, seed: u64) -> Vec<f64> {
    let mut s = seed | 1;
    (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 11) as f64 / (1u64 << 52) as f64 - 1.0
        })
        .collect()
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// The coarsest level is factorised on its free DOFs only (no shift needed here) and
/// refactorises in place; its solve is the free block's: zero on fixed DOFs, the dense
/// solution of the free rows elsewhere.
#[test]
fn coarsest_factor_is_the_free_block_refactorised_in_place() {
    let (body, sim) = crate::test_scenes::constrained_half_filled_box();
    let a = sim.system_matrix(1.0, 1e-3, 0.0);
    let mask = sim.constraints().fixed.clone();
    for coarse in [30, 1000] {
        let params = MultigridParams { coarse_max_dofs: coarse, ..Default::default() };
        let mg = Multigrid::new(LevelOperators::new(&body.hierarchy, a.clone(), &mask, &params), params);
        let level = &mg.ops.levels[mg.coarsest];
        let free: Vec<usize> = (0..level.fixed.len()).filter(|&i| !level.fixed[i]).collect();
        assert!(free.len() < level.fixed.len(), "the coarsest level has fixed DOFs");
        let solver = mg.coarse.as_ref().unwrap();
        assert_eq!(solver.free_count(), free.len());
        assert_eq!(mg.coarse_shift, 0.0);
        assert!(solver.refactors_in_place());
        // (faer's automatic choice would take the simplicial factor for these sizes.)
        assert!(solver.is_supernodal());
        let b = random(level.fixed.len(), 5);
        let mut x = vec![1.0; b.len()];
        solver.solve_homogeneous(&b, &mut x);
        let mut dense = nalgebra::DMatrix::<f64>::zeros(level.fixed.len(), level.fixed.len());
        for (r, c, v) in level.a.triplets(&[(1.0, &level.a.vals)]) {
            dense[(r, c)] += v;
        }
        let block = nalgebra::DMatrix::from_fn(free.len(), free.len(), |i, j| dense[(free[i], free[j])]);
        let rhs = nalgebra::DVector::from_fn(free.len(), |i, _| b[free[i]]);
        let want = block.cholesky().expect("free block SPD").solve(&rhs);
        for (k, &i) in free.iter().enumerate() {
            assert!((x[i] - want[k]).abs() <= 1e-9 * want.amax(), "DOF {i}: {} against {}", x[i], want[k]);
        }
        assert!((0..b.len()).filter(|&i| level.fixed[i]).all(|i| x[i] == 0.0));
        // Where a shift is needed (the realtime liver's coarsest level), it is folded
        // into the diagonal entries: the values a refactorisation gathers are the
        // triplets' bits, one per entry.
        let diagonal = diagonal_blocks(&level.a);
        for shift in [0.0, 1e-3] {
            let trip = coarsest_triplets(&level.a, shift);
            assert!(trip.iter().enumerate().all(|(k, t)| coarsest_triplet_value(&level.a, shift, &diagonal, k).to_bits() == t.2.to_bits()));
            assert!(DirectSolver::new(level.fixed.len(), &trip, &level.fixed).unwrap().refactors_in_place());
        }
    }
}

/// The V-cycle and BPX are symmetric positive definite on the free DOFs: for random
/// `x, y`, `xᵀ B y = yᵀ B x` and `xᵀ B x > 0` (fixed DOFs are masked to zero).
#[test]
fn preconditioners_are_symmetric_positive_definite_on_random_vectors() {
    let (body, mut sim) = crate::test_scenes::constrained_half_filled_box();
    let a = sim.system_matrix(1.0, 1e-3, 0.0);
    let mask = sim.constraints().fixed.clone();
    for coarse in [30, 1000] {
        let params = MultigridParams { coarse_max_dofs: coarse, ..Default::default() };
        let ops = LevelOperators::new(&body.hierarchy, a.clone(), &mask, &params);
        let mut bpx = Bpx::new(&ops, true);
        let mut mg = Multigrid::new(ops, params);
        // coarse 30: four levels, the first coarse one solved by two V-cycles.
        assert_eq!(mg.first_coarse_single_cycle(), coarse == 1000);
        let n = mask.len();
        for trial in 0..5 {
            let mut x = random(n, 11 + trial);
            let mut y = random(n, 97 + trial);
            for i in 0..n {
                if mask[i] {
                    x[i] = 0.0;
                    y[i] = 0.0;
                }
            }
            for name in ["multigrid", "bpx"] {
                let mut pre: Box<dyn Preconditioner + '_> =
                    if name == "multigrid" { Box::new(mg.with(&body.hierarchy)) } else { Box::new(bpx.with(&body.hierarchy)) };
                let (bx, _) = crate::test_scenes::assert_symmetric_positive(&mut *pre, &x, &y, 1e-10, &format!("{name} (coarse {coarse})"));
                for i in 0..n {
                    if mask[i] {
                        assert_eq!(bx[i], 0.0, "{name}: fixed DOF {i} stays zero");
                    }
                }
            }
        }
    }
}
