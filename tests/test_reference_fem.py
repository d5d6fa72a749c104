"""The nodal solution against scikit-fem's ElementHex1 (an independent trilinear
hexahedron code), DESIGN.md section 9: on a full box, and on bodies whose boundary cells
are partly filled, against scikit-fem with the fill-weighted stiffness and load of
DESIGN.md section 3 (K_c = fill_c K_e, f_c = fill_c ρ g ∫ H) assembled element by element."""

import numpy as np
import pytest

import octoflex as of
from conftest import unit_beam

skfem = pytest.importorskip("skfem")

TIP = np.array([[1.0, 1.0, 1.0]])


def skfem_cantilever(n: int, load: str):
    from skfem import Basis, ElementHex1, ElementVector, MeshHex, asm, condense, solve
    from skfem.models.elasticity import lame_parameters, linear_elasticity
    from skfem import LinearForm

    m = MeshHex.init_tensor(*(np.linspace(0, 1, n + 1),) * 3)
    e = ElementVector(ElementHex1())
    basis = Basis(m, e, intorder=3)  # 2x2x2 Gauss, as octoflex
    lam, mu = lame_parameters(1e5, 0.3)
    K = asm(linear_elasticity(lam, mu), basis)
    if load == "gravity":
        @LinearForm
        def grav(v, w):
            return 1000.0 * -9.81 * v[2]
        f = asm(grav, basis)
    else:
        f = np.zeros(K.shape[0])
        corner = np.where(np.all(np.isclose(m.p.T, [1, 1, 1]), axis=1))[0][0]
        f[basis.nodal_dofs[2, corner]] = -10.0
    D = basis.get_dofs(lambda x: np.isclose(x[0], 0.0)).all()
    u = solve(*condense(K, f, D=D))
    return m.p.T, u[basis.nodal_dofs].T


def skfem_fill_weighted(body, fill_of_cell, young, nu, density, gravity, fixed_lo, fixed_hi):
    """scikit-fem on the active fine cells of ``body`` (the root's tensor grid restricted to
    them), each element's Lamé parameters and density multiplied by
    ``fill_of_cell(ijk)`` (ijk: (m, 3) int64 lattice coordinates -> (m,) float64), the
    nodes inside [fixed_lo, fixed_hi] fixed, under gravity. Returns the node positions
    (p, 3) and displacements (p, 3)."""
    from skfem import BilinearForm, Basis, ElementHex0, ElementHex1, ElementVector, LinearForm, MeshHex, asm, condense, solve
    from skfem.helpers import ddot, sym_grad, trace
    from skfem.models.elasticity import lame_parameters

    level = body.max_level
    h, origin, n = body.cell_size(level), np.asarray(body.root[0]), 2 ** level
    grid = MeshHex.init_tensor(*(origin[a] + h * np.arange(n + 1) for a in range(3)))
    low = np.rint((grid.p[:, grid.t].min(axis=1).T - origin) / h).astype(np.int64)
    active = {tuple(c) for c in np.asarray(body.cells(level)).tolist()}
    keep = np.array([tuple(c) in active for c in low.tolist()])
    assert keep.sum() == len(active)
    mesh = grid.restrict(np.flatnonzero(keep))
    basis = Basis(mesh, ElementVector(ElementHex1()), intorder=3)
    fill = basis.with_element(ElementHex0()).interpolate(fill_of_cell(low[keep]))
    lam, mu = lame_parameters(young, nu)

    @BilinearForm
    def stiffness(u, v, w):
        e, ev = sym_grad(u), sym_grad(v)
        return w.fill * (2 * mu * ddot(e, ev) + lam * trace(e) * trace(ev))

    @LinearForm
    def weight(v, w):
        return w.fill * density * (gravity[0] * v[0] + gravity[1] * v[1] + gravity[2] * v[2])

    K, f = asm(stiffness, basis, fill=fill), asm(weight, basis, fill=fill)
    fixed = np.all((mesh.p.T >= fixed_lo) & (mesh.p.T <= fixed_hi), axis=1)
    u = solve(*condense(K, f, D=basis.nodal_dofs[:, fixed].ravel()))
    return mesh.p.T, u[basis.nodal_dofs].T


@pytest.mark.parametrize("load", ["gravity", "corner"])
def test_full_box_equals_scikit_fem(load):
    n = 8
    pts, u_ref = skfem_cantilever(n, load)
    sim = unit_beam(3)
    if load == "gravity":
        sim.gravity = [0, 0, -9.81]
    else:
        sim.add_force([1, 1, 1], [0, 0, -10.0])
    sim.solve_static_direct()
    mine = sim.probe(pts)
    err = np.linalg.norm(mine - u_ref) / np.linalg.norm(u_ref)
    assert err < 1e-10, err
    tip = sim.probe(TIP)[0, 2]
    ref_tip = {"gravity": -0.2803787113, "corner": -0.007125884863}[load]
    assert abs(tip / ref_tip - 1) < 1e-9


@pytest.mark.parametrize("load", ["gravity", "corner"])
def test_512_element_cg_solution_equals_scikit_fem(load):
    """The issue's check: 512 elements, the tip z-displacement within 1e-6 relative of an
    independent code and the whole nodal field within 1e-6, for CG in both bases."""
    pts, u_ref = skfem_cantilever(8, load)
    ref_tip = u_ref[np.flatnonzero(np.all(np.isclose(pts, TIP), axis=1))[0], 2]
    for basis in ("nodal", "hierarchical"):
        sim = unit_beam(3, basis=basis, tolerance=1e-10, max_iterations=5000)
        if load == "gravity":
            sim.gravity = [0, 0, -9.81]
        else:
            sim.add_force([1, 1, 1], [0, 0, -10.0])
        sim.solve_static()
        tip = sim.probe(TIP)[0, 2]
        assert abs(tip / ref_tip - 1) < 1e-6, (basis, tip, ref_tip)
        err = np.linalg.norm(sim.probe(pts) - u_ref) / np.linalg.norm(u_ref)
        assert err < 1e-6, (basis, err)


def test_32_cubed_gravity_reference_value():
    sim = unit_beam(5, basis="jacobi", tolerance=1e-10, max_iterations=5000)
    sim.gravity = [0, 0, -9.81]
    sim.solve_static()
    tip = sim.probe(TIP)[0, 2]
    assert abs(tip / -0.2863138168 - 1) < 1e-7, tip


def _solve(body, young, nu, density, gravity, lo, hi):
    sim = of.Simulation(body, of.Material(young=young, poisson=nu, density=density), law="linear", gravity=gravity)
    sim.fix_box(list(lo), list(hi))
    sim.solve_static_direct()
    return sim


def test_partly_filled_box_equals_scikit_fem_with_analytic_fills():
    """A box off the level-3 grid: its boundary cells are filled 0.4, 0.6 (products where
    they meet); the fills of the oracle are the 1-D interval overlaps computed here, so a
    wrong fill, a wrong weighting of stiffness or of the load, or a missing partial cell
    all show up in the displacements."""
    lo, hi = np.array([0.0, 0.0, 0.0]), np.array([1.0, 0.8, 0.575])
    body = of.Body.box_(lo.tolist(), hi.tolist(), max_level=3, root=([0, 0, 0], 1.0))
    h = body.cell_size(3)

    def overlap(ijk):
        a = ijk * h
        return np.prod(np.clip(np.minimum(a + h, hi) - np.maximum(a, lo), 0, None) / h, axis=1)

    fills = np.asarray(body.fill(3))
    assert set(np.round(fills, 12)) == {1.0, 0.4, 0.6, 0.24}, "the test needs partly filled cells of several kinds"
    assert np.allclose(fills, overlap(np.asarray(body.cells(3))), rtol=0, atol=1e-12)
    g, fix_lo, fix_hi = [0.0, 0.0, -9.81], [-1, -1, -1], [0.0, 2, 2]
    sim = _solve(body, 3e4, 0.3, 1000.0, g, fix_lo, fix_hi)
    pts, ref = skfem_fill_weighted(body, overlap, 3e4, 0.3, 1000.0, g, fix_lo, fix_hi)
    err = np.linalg.norm(sim.probe(pts) - ref) / np.linalg.norm(ref)
    assert err < 1e-10, err


def test_mesh_body_with_fractional_fills_equals_fill_weighted_scikit_fem():
    """An ellipsoid (an icosphere scaled unequally) at level 3: most active cells are
    partly filled, down to 0.1 %. scikit-fem with each element weighted by octoflex's fill
    gives the same nodal field; weighting by 1 or by fill² does not (by 14 % and 6 %),
    so the comparison tells the weightings apart."""
    from octoflex.shapes import icosphere

    v, f = icosphere(3, radius=0.4, center=(0.5, 0.5, 0.5))
    body = of.Body.from_mesh(v @ np.diag([1.3, 0.8, 1.0]), f, max_level=3)
    cells, fills = np.asarray(body.cells(3)), np.asarray(body.fill(3))
    assert (fills < 1).sum() > len(fills) / 2 and fills.min() < 0.01
    by_cell = {tuple(c): w for c, w in zip(cells.tolist(), fills)}

    def octoflex_fill(ijk):
        return np.array([by_cell[tuple(c)] for c in ijk.tolist()])

    X = body.node_positions()
    lo, hi = X.min(0), X.max(0)
    fix_lo, fix_hi = lo - 1, [hi[0] + 1, hi[1] + 1, lo[2] + 0.3 * (hi[2] - lo[2])]
    g = [0.3, 0.0, -9.81]
    sim = _solve(body, 2e4, 0.35, 1100.0, g, fix_lo, fix_hi)
    pts, ref = skfem_fill_weighted(body, octoflex_fill, 2e4, 0.35, 1100.0, g, fix_lo, fix_hi)
    mine = sim.probe(pts)
    err = np.linalg.norm(mine - ref) / np.linalg.norm(ref)
    assert err < 1e-10, err
    for wrong in (lambda ijk: np.ones(len(ijk)), lambda ijk: octoflex_fill(ijk) ** 2):
        _, other = skfem_fill_weighted(body, wrong, 2e4, 0.35, 1100.0, g, fix_lo, fix_hi)
        assert np.linalg.norm(mine - other) / np.linalg.norm(other) > 0.03
