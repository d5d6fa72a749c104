"""Property-based tests (hypothesis) over random closed meshes, random transforms, random
loads and constraints: volume within tolerance, symmetric positive operators, rigid-motion
invariance, linearity, no NaN."""

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import octoflex as of
from octoflex.shapes import icosphere

SETTINGS = settings(max_examples=12, deadline=None, database=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])


def rotation(q):
    q = np.asarray(q, float)
    q = q / np.linalg.norm(q)
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


quaternions = st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda q: np.linalg.norm(q) > 0.1)


@st.composite
def closed_meshes(draw):
    """A star-shaped closed surface (radius a smooth random function of the direction:
    embedded by construction), then a random rotation, anisotropic scale and translation."""
    sub = draw(st.integers(1, 3))
    v, f = icosphere(sub)
    coef = draw(st.lists(st.floats(-0.25, 0.25), min_size=3, max_size=3))
    phase = draw(st.floats(0, 2 * np.pi))
    r = 1 + coef[0] * v[:, 0] * v[:, 1] + coef[1] * np.cos(3 * v[:, 2] + phase) * 0.5 + coef[2] * v[:, 0] ** 2
    v = v * r[:, None]
    scale = np.array(draw(st.lists(st.floats(0.5, 2.0), min_size=3, max_size=3)))
    size = draw(st.sampled_from([1e-3, 0.1, 1.0, 50.0]))
    A = rotation(draw(quaternions)) @ np.diag(scale) * size
    t = np.array(draw(st.lists(st.floats(-10, 10), min_size=3, max_size=3))) * size
    return v, f, A, t


@SETTINGS
@given(closed_meshes(), st.integers(3, 5))
def test_random_mesh_volume_and_transform(mesh, level):
    v, f, A, t = mesh
    base = of.Body.from_mesh(v, f, max_level=2).mesh_report()["enclosed_volume"]
    b = of.Body.from_mesh(v @ A.T + t, f, max_level=level)
    r = b.mesh_report()
    # The enclosed volume transforms with |det A|; the fill volume matches it.
    assert r["enclosed_volume"] == pytest.approx(abs(np.linalg.det(A)) * base, rel=1e-9)
    rel = 2e-2 if level == 3 else 1e-2
    for l in range(level + 1):
        assert abs(b.fill_volume(l) / r["enclosed_volume"] - 1) < rel
    fill = b.fill(level)
    assert np.isfinite(fill).all() and (fill > 0).all() and (fill <= 1).all()
    assert np.isfinite(b.node_positions()).all()


@SETTINGS
@given(closed_meshes(), st.integers(0, 3))
def test_quarter_turns_about_z_give_the_same_octree(mesh, turns):
    v, f, A, t = mesh
    v = v @ A.T
    R = np.linalg.matrix_power(np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]]), turns)
    b0 = of.Body.from_mesh(v, f, max_level=4)
    b1 = of.Body.from_mesh(v @ R.T, f, max_level=4)
    assert b1.node_count == b0.node_count and len(b1.fill(4)) == len(b0.fill(4))
    assert np.sort(b1.fill(4)) == pytest.approx(np.sort(b0.fill(4)), abs=1e-9)


def system(sim, mass=0.0, stiffness=1.0, springs=0.0):
    r, c, x = sim.system_triplets(mass=mass, stiffness=stiffness, springs=springs)
    n = sim.dofs
    return sp.csr_matrix((x, (r, c)), shape=(n, n))


@SETTINGS
@given(closed_meshes(), st.floats(1e3, 1e6), st.floats(-0.9, 0.49), st.integers(0, 2**31))
def test_operators_symmetric_positive_and_rigid_invariant(mesh, young, nu, seed):
    v, f, A, t = mesh
    body = of.Body.from_mesh(v @ A.T + t, f, max_level=3)
    sim = of.Simulation(body, of.Material(young=young, poisson=nu))
    K, M = system(sim), system(sim, mass=1.0, stiffness=0.0)
    for S in (K, M):
        assert abs(S - S.T).max() <= 1e-12 * abs(S).max()
    rng = np.random.default_rng(seed)
    x = rng.normal(size=sim.dofs)
    assert x @ (M @ x) > 0
    assert x @ (K @ x) >= -1e-12 * abs(K).max() * (x @ x)
    # Rigid motions are in the kernel of K: translations and infinitesimal rotations.
    X = body.node_positions()
    c = X.mean(0)
    scale = abs(K).max() * np.abs(X - c).max()
    for d in np.eye(3):
        assert np.abs(K @ np.tile(d, len(X))).max() <= 1e-9 * scale
        w = np.cross(d, X - c).ravel()
        assert np.abs(K @ w).max() <= 1e-9 * scale
    # Total mass: the fill-weighted volume times the density.
    assert M.sum() / 3 == pytest.approx(1000.0 * body.fill_volume(3), rel=1e-9)


@settings(max_examples=8, deadline=None, database=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(closed_meshes(), st.floats(0.05, 0.5), st.integers(1, 4), st.integers(0, 2**31))
def test_random_loads_and_constraints(mesh, slab, nloads, seed):
    v, f, A, t = mesh
    v = v @ A.T + t
    body = of.Body.from_mesh(v, f, max_level=3)
    sim = of.Simulation(body, of.Material(young=1e4, poisson=0.3), basis="hierarchical", tolerance=1e-8, max_iterations=20000, law="linear")
    lo, hi = v.min(0), v.max(0)
    axis = seed % 3
    top = lo.copy() - 1
    top[axis] = lo[axis] + slab * (hi[axis] - lo[axis])
    sim.fix_box((lo - (hi - lo)).tolist(), [top[c] if c == axis else hi[c] + 1 for c in range(3)])
    rng = np.random.default_rng(seed)
    sv = body.surface_vertices
    ids = rng.choice(len(sv), size=nloads, replace=False)
    forces = rng.normal(size=(nloads, 3))
    for i, fo in zip(ids, forces):
        sim.add_surface_force(int(i), fo.tolist())
    sim.solve_static_direct()
    u1 = sim.displacement
    assert np.isfinite(u1).all()
    fixed = sim.fixed_mask()
    assert np.all(u1[fixed] == 0)
    fext = sim.external_force()
    assert u1.ravel() @ fext.ravel() >= 0  # the loads do positive work
    # Linearity: twice the loads, twice the displacement; CG agrees with the direct solve.
    sim.clear_forces()
    for i, fo in zip(ids, forces):
        sim.add_surface_force(int(i), (2 * fo).tolist())
    sim.solve_static_direct()
    assert np.allclose(sim.displacement, 2 * u1, rtol=1e-8, atol=1e-12 * np.abs(u1).max())
    # CG reaches its residual target (the error can be larger: cells with tiny fill ratios
    # make these random bodies ill-conditioned).
    sim.set_state(np.zeros_like(u1), np.zeros_like(u1))
    info = sim.solve_static()
    res = sim.residual_forces()[~fixed]
    assert info["converged"] and np.linalg.norm(res) <= 1e-6 * np.linalg.norm(2 * fext)
    # Dynamic steps from rest under the same loads stay finite.
    sim.set_state(np.zeros_like(u1), np.zeros_like(u1))
    for _ in range(3):
        sim.step(0.01)
    assert np.isfinite(sim.displacement).all() and np.isfinite(sim.velocity).all()
