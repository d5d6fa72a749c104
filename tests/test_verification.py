"""DESIGN.md section 9 from Python: patch test, bases agree, Algorithm 1, balances,
oscillation period, long damped runs."""

import numpy as np
import pytest
import scipy.linalg
import scipy.sparse as sp

import octoflex as of
from conftest import unit_beam


def test_patch_test_linear_field_exact_and_constant_stress():
    body = of.Body.box_([0, 0, 0], [1, 1, 1], max_level=2, root=([0, 0, 0], 1.0))
    sim = of.Simulation(body, of.Material(), basis="hierarchical", tolerance=1e-13, max_iterations=2000, law="linear")
    G = np.array([[1e-3, 2e-4, -3e-4], [5e-4, -1e-3, 7e-4], [-2e-4, 3e-4, 8e-4]])
    c = np.array([1e-4, -2e-4, 3e-4])
    X = body.node_positions()
    on_boundary = np.where(np.any((X < 1e-12) | (X > 1 - 1e-12), axis=1))[0]
    for i in on_boundary:
        sim.fix_nodes(np.array([i]), displacement=(G @ X[i] + c).tolist())
    sim.solve_static()
    assert np.abs(sim.displacement - (X @ G.T + c)).max() < 1e-14
    # Constant strain: every interior node is in equilibrium (zero residual force).
    r = sim.residual_forces()
    interior = np.setdiff1d(np.arange(len(X)), on_boundary)
    assert np.abs(r[interior]).max() < 1e-9


def test_hierarchical_and_nodal_equal_direct(sphere_mesh):
    v, f = sphere_mesh
    body = of.Body.from_mesh(v, f, max_level=4)
    sim = of.Simulation(body, of.Material(poisson=0.4), gravity=[0, -9.81, 0], tolerance=1e-11, max_iterations=20000)
    sim.fix_box([-1, -1, -1], [2, 2, 0.3])
    sim.add_force([0.5, 0.5, 0.85], [1, 2, 3])
    sim.solve_static_direct()
    ref = sim.displacement
    for basis in of.BASES:
        sim.reset()
        sim.basis = basis
        sim.solve_static()
        assert np.linalg.norm(sim.displacement - ref) < 1e-8 * np.linalg.norm(ref), basis


def test_algorithm1_equals_st_k_s(sphere_mesh):
    v, f = sphere_mesh
    body = of.Body.from_mesh(v, f, max_level=2)
    mat = of.Material(young=2e4, poisson=0.35, density=800)
    Kh, Mh = of.algorithm1_matrices(body, mat)
    sim = of.Simulation(body, mat)
    n = body.node_count
    r, c, val = sim.system_triplets(stiffness=1.0)
    K = sp.coo_matrix((val, (r, c)), shape=(3 * n, 3 * n)).tocsr()
    r, c, val = sim.system_triplets(mass=1.0, stiffness=0.0)
    M = sp.coo_matrix((val, (r, c)), shape=(3 * n, 3 * n)).tocsr()
    nc = body.coefficient_count
    S = np.zeros((3 * n, 3 * nc))
    for j in range(3 * nc):
        e = np.zeros(3 * nc)
        e[j] = 1
        S[:, j] = of.hierarchical_to_nodal(body, e.reshape(-1, 3)).ravel()
    assert np.abs(S.T @ (K @ S) - Kh).max() <= 1e-12 * np.abs(Kh).max()
    assert np.abs(S.T @ (M @ S) - Mh).max() <= 1e-12 * np.abs(Mh).max()
    # Sᵀ from the binding is the transpose of S.
    g = np.random.default_rng(0).normal(size=(n, 3))
    assert np.allclose(of.nodal_to_hierarchical(body, g).ravel(), S.T @ g.ravel())


def test_mass_gravity_resultant_and_reactions(sphere_mesh):
    v, f = sphere_mesh
    body = of.Body.from_mesh(v, f, max_level=4)
    mat = of.Material(density=1100)
    sim = of.Simulation(body, mat, gravity=[0, 0, -9.81])
    m = sim.total_mass()
    assert m == pytest.approx(1100 * body.fill_volume(4), rel=1e-12)
    assert m == pytest.approx(1100 * 4 / 3 * np.pi * 0.4**3, rel=5e-3)
    F = sim.external_force().sum(axis=0)
    assert F == pytest.approx([0, 0, -9.81 * m], rel=1e-12, abs=1e-9)
    sim.fix_box([-1, -1, -1], [2, 2, 0.3])
    sim.add_force([0.5, 0.5, 0.8], [0.5, 0.0, 0.0])
    sim.solve_static_direct()
    reactions = sim.residual_forces().sum(axis=0)
    assert reactions + np.array([0.5, 0, -9.81 * m]) == pytest.approx(np.zeros(3), abs=1e-8 * 9.81 * m)


def test_undamped_period_matches_lowest_eigenvalue():
    sim = unit_beam(2)
    n = sim.body.node_count
    r, c, val = sim.system_triplets(stiffness=1.0)
    K = sp.coo_matrix((val, (r, c)), shape=(3 * n, 3 * n)).toarray()
    r, c, val = sim.system_triplets(mass=1.0, stiffness=0.0)
    M = sp.coo_matrix((val, (r, c)), shape=(3 * n, 3 * n)).toarray()
    free = ~sim.fixed_mask().ravel()
    w2, modes = scipy.linalg.eigh(K[np.ix_(free, free)], M[np.ix_(free, free)], subset_by_index=[0, 0])
    omega = np.sqrt(w2[0])
    period = 2 * np.pi / omega
    u0 = np.zeros(3 * n)
    u0[free] = modes[:, 0] * 0.01 / np.abs(modes[:, 0]).max()
    sim.set_state(u0.reshape(-1, 3), np.zeros((n, 3)))
    sim.basis = "jacobi"
    sim.tolerance = 1e-12
    dt = period / 400
    proj = []
    Mf = M @ u0
    for _ in range(1200):
        sim.step(dt)
        proj.append(sim.displacement.ravel() @ Mf)
    proj = np.array(proj)
    t = dt * (1 + np.arange(len(proj)))
    # Upward zero crossings, linearly interpolated.
    idx = np.where((proj[:-1] < 0) & (proj[1:] >= 0))[0]
    crossings = t[idx] - proj[idx] * dt / (proj[idx + 1] - proj[idx])
    measured = np.diff(crossings).mean()
    assert abs(measured / period - 1) < 0.02, (measured, period)


def test_ten_thousand_damped_steps_stay_finite_and_lose_energy():
    body = of.Body.box_([0, 0, 0], [1, 1, 1], max_level=2, root=([0, 0, 0], 1.0))
    sim = of.Simulation(body, of.Material(rayleigh_stiffness=0.01, rayleigh_mass=0.5), basis="jacobi",
                        tolerance=1e-8, gravity=[0, 0, -9.81], law="linear")
    sim.fix_box([-1, -1, -1], [0, 2, 2])
    sim.add_surface_spring(int(np.argmax(body.surface_vertices.sum(1))), [1.2, 1.0, 1.3], 2e3)
    totals = []
    for k in range(10_000):
        sim.step(0.01)
        if k % 500 == 499:
            e = sim.energies()
            totals.append(sum(e.values()))
    assert np.isfinite(sim.displacement).all()
    # Mechanical energy (kinetic + elastic + potentials) never grows under damping.
    assert all(b <= a + 1e-9 * abs(a) for a, b in zip(totals, totals[1:]))
    assert np.abs(sim.velocity).max() < 1e-6


def test_fixed_iteration_budget_mode():
    sim = unit_beam(3, basis="hierarchical", tolerance=0.0, max_iterations=10)
    sim.gravity = [0, 0, -9.81]
    info = sim.step(0.01)
    assert info["iterations"] == 10 and not info["converged"]
    info = sim.step(0.01)  # warm start
    assert info["iterations"] == 10


def test_warm_start_reduces_iterations():
    sim = unit_beam(3, basis="hierarchical", tolerance=1e-8)
    sim.gravity = [0, 0, -9.81]
    a = sim.solve_static()["iterations"]
    sim.gravity = [0, 0, -9.0]
    b = sim.solve_static()["iterations"]  # starts from the previous solution
    sim.reset()
    c = sim.solve_static()["iterations"]
    assert b < c and a > 0
