"""Property-based tests (hypothesis) over random closed meshes, random transforms, random
loads and constraints: volume within tolerance, symmetric operators whose kernel is exactly
the rigid motions, the exact energy of a constant strain (the patch test), the mass and its
first moment, loads distributed as the transpose of the displacement interpolation
(reciprocity), the scaling of displacements with the body's size, no NaN.

The examples are drawn afresh on every run (not derandomised): a failure prints the example
and a `@reproduce_failure` blob to replay it. OCTOFLEX_PROPERTY_EXAMPLES=200 draws more."""

import os

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import octoflex as of
from octoflex.shapes import icosphere

EXAMPLES = int(os.environ.get("OCTOFLEX_PROPERTY_EXAMPLES", "12"))
SETTINGS = settings(max_examples=EXAMPLES, deadline=None, database=None, derandomize=False, print_blob=True,
                    suppress_health_check=[HealthCheck.too_slow])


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


def lame(young, nu):
    return young * nu / ((1 + nu) * (1 - 2 * nu)), young / (2 * (1 + nu))


@SETTINGS
@given(closed_meshes(), st.floats(1e3, 1e6), st.floats(-0.9, 0.49),
       st.lists(st.floats(-1, 1), min_size=9, max_size=9).map(lambda g: np.reshape(g, (3, 3))))
def test_operators_rigid_kernel_patch_test_and_mass(mesh, young, nu, G):
    v, f, A, t = mesh
    body = of.Body.from_mesh(v @ A.T + t, f, max_level=3)
    sim = of.Simulation(body, of.Material(young=young, poisson=nu), law="linear")
    K, M = system(sim), system(sim, mass=1.0, stiffness=0.0)
    for S in (K, M):
        assert abs(S - S.T).max() <= 1e-12 * abs(S).max()
    # The kernel of K is the 6 rigid motions and nothing else (no hourglass or other
    # zero-energy mode); the smallest non-rigid stiffness scales with the smallest fill.
    # (The spectrum of the same mesh at level 2: the same elements, a cheaper dense solve.)
    coarse = of.Body.from_mesh(v @ A.T + t, f, max_level=2)
    small = of.Simulation(coarse, of.Material(young=young, poisson=nu), law="linear")
    ev = np.linalg.eigvalsh(system(small).toarray())
    assert abs(ev[:6]).max() <= 1e-12 * ev[-1], ev[:8] / ev[-1]
    assert ev[6] >= 1e-3 * np.min(coarse.fill(2)) * ev[-1], (ev[6] / ev[-1], np.min(coarse.fill(2)))
    np.linalg.cholesky(system(small, mass=1.0, stiffness=0.0).toarray())  # M is positive definite (else LinAlgError)
    fill = np.asarray(body.fill(3))
    X = body.node_positions()
    c = X.mean(0)
    scale = abs(K).max() * np.abs(X - c).max()
    for d in np.eye(3):
        assert np.abs(K @ np.tile(d, len(X))).max() <= 1e-9 * scale
        assert np.abs(K @ np.cross(d, X - c).ravel()).max() <= 1e-9 * scale
    # Patch test: a linear field u = G x has the constant strain e = sym(G), which trilinear
    # cells and 2x2x2 Gauss points represent exactly: its energy is the fill volume times
    # lam tr(e)^2 + 2 mu e:e, and it leaves no force on the nodes all of whose 8 cells are
    # full (a wrong element, quadrature, h-scaling or fill weighting fails one of these).
    u = ((X - c) @ G.T).ravel()
    e = 0.5 * (G + G.T)
    lam, mu = lame(young, nu)
    V = body.fill_volume(3)
    assert u @ (K @ u) == pytest.approx(V * (lam * np.trace(e) ** 2 + 2 * mu * np.sum(e * e)), rel=1e-9)
    cells = np.asarray(body.cell_nodes())
    full = np.zeros(len(X), int)
    np.add.at(full, cells[fill == 1.0].ravel(), 1)
    inner = full == 8
    Ku = (K @ u).reshape(-1, 3)
    assert np.abs(Ku[inner]).max(initial=0) <= 1e-9 * scale * np.abs(G).max()
    # Mass: the density times the fill volume, and its first moment the density times
    # Σ fill h³ (cell centre), for every direction of motion.
    h = body.cell_size(3)
    centres = np.asarray(body.root[0]) + (np.asarray(body.cells(3)) + 0.5) * h
    moment = 1000.0 * (fill[:, None] * h ** 3 * centres).sum(0)
    for d in range(3):
        ones, along = np.zeros((len(X), 3)), np.zeros((len(X), 3))
        ones[:, d], along[:, d] = 1, X[:, d]
        assert ones.ravel() @ (M @ ones.ravel()) == pytest.approx(1000.0 * V, rel=1e-9)
        assert ones.ravel() @ (M @ along.ravel()) == pytest.approx(moment[d], rel=1e-9, abs=1e-9 * 1000.0 * V * np.abs(X).max())


def _surface_displacement(sim, body):
    # Probed, not deformed_surface() - rest: on a body 150 m from the origin that difference
    # keeps only ~1e-7 of a 1e-7 m displacement.
    return sim.probe(np.asarray(body.surface_vertices))


def _static(body, fix_lo, fix_hi, loads, young=1e4):
    sim = of.Simulation(body, of.Material(young=young, poisson=0.3), basis="hierarchical", law="linear",
                        tolerance=1e-8, max_iterations=20000)
    sim.fix_box(fix_lo, fix_hi)
    for i, fo in loads:
        sim.add_surface_force(int(i), list(fo))
    sim.solve_static_direct()
    return sim


@settings(max_examples=max(1, (2 * EXAMPLES) // 3), deadline=None, database=None, derandomize=False, print_blob=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(closed_meshes(), st.floats(0.05, 0.5), st.integers(1, 4), st.integers(0, 2**31))
def test_random_loads_and_constraints(mesh, slab, nloads, seed):
    v, f, A, t = mesh
    v = v @ A.T + t
    body = of.Body.from_mesh(v, f, max_level=3)
    lo, hi = v.min(0), v.max(0)
    axis = seed % 3
    top = lo.copy() - 1
    top[axis] = lo[axis] + slab * (hi[axis] - lo[axis])
    fix_lo, fix_hi = (lo - (hi - lo)).tolist(), [top[c] if c == axis else hi[c] + 1 for c in range(3)]
    rng = np.random.default_rng(seed)
    ids = rng.choice(len(body.surface_vertices), size=2 * nloads, replace=False)
    forces = rng.normal(size=(2 * nloads, 3))
    set_a, set_b = list(zip(ids[:nloads], forces[:nloads])), list(zip(ids[nloads:], forces[nloads:]))
    sim = _static(body, fix_lo, fix_hi, set_a)
    u1 = sim.displacement
    assert np.isfinite(u1).all()
    fixed = sim.fixed_mask()
    assert np.all(u1[fixed] == 0)
    # A force on a surface point goes to the nodes with the weights that interpolate the
    # point's displacement from them: the nodal work u·f equals the work at the points.
    fext = sim.external_force()
    w_nodes = u1.ravel() @ fext.ravel()
    ua = _surface_displacement(sim, body)
    w_points = sum(fo @ ua[i] for i, fo in set_a)
    assert w_nodes == pytest.approx(w_points, rel=1e-9)
    # Reciprocity (Maxwell-Betti): the work of loads B on the displacement of loads A equals
    # the work of A on the displacement of B (a symmetric K and consistent load weights).
    ub = _surface_displacement(_static(body, fix_lo, fix_hi, set_b), body)
    w_ab = sum(fo @ ua[i] for i, fo in set_b)
    w_ba = sum(fo @ ub[i] for i, fo in set_a)
    assert w_ab == pytest.approx(w_ba, rel=1e-9, abs=1e-12 * (np.abs(ua).max() + np.abs(ub).max()) * np.abs(forces).sum())
    # Size: the same body twice as large (an exact scaling in binary: the same octree and
    # fills) under the same point forces moves half as much (K_e ∝ E h).
    big = of.Body.from_mesh(2 * v, f, max_level=3)
    assert np.array_equal(big.fill(3), body.fill(3))
    u2 = _surface_displacement(_static(big, [2 * x for x in fix_lo], [2 * x for x in fix_hi], set_a), big)
    assert np.abs(u2 - ua / 2).max() <= 1e-9 * np.abs(ua).max()
    # CG reaches its residual target (the error can be larger: cells with tiny fill ratios
    # make these random bodies ill-conditioned).
    sim.set_state(np.zeros_like(u1), np.zeros_like(u1))
    info = sim.solve_static()
    res = sim.residual_forces()[~fixed]
    assert info["converged"] and np.linalg.norm(res) <= 1e-6 * np.linalg.norm(fext)
    # Dynamic steps from rest under the same loads stay finite.
    sim.set_state(np.zeros_like(u1), np.zeros_like(u1))
    for _ in range(3):
        sim.step(0.01)
    assert np.isfinite(sim.displacement).all() and np.isfinite(sim.velocity).all()
