"""The nodal solution on a full box against scikit-fem's ElementHex1 (an independent
trilinear hexahedron code), DESIGN.md section 9."""

import numpy as np
import pytest

from conftest import unit_beam

skfem = pytest.importorskip("skfem")


def skfem_cantilever(n: int, load: str):
    from skfem import Basis, ElementHex1, ElementVector, MeshHex, asm, condense, solve
    from skfem.models.elasticity import lame_parameters, linear_elasticity
    from skfem.helpers import dot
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
    tip = sim.probe(np.array([[1.0, 1.0, 1.0]]))[0, 2]
    ref_tip = {"gravity": -0.2803787113, "corner": -0.007125884863}[load]
    assert abs(tip / ref_tip - 1) < 1e-9


@pytest.mark.parametrize("load", ["gravity", "corner"])
def test_512_element_tip_with_cg_to_1e6(load):
    """The issue's check: 512 elements, tip z-displacement within 1e-6 relative of an
    independent code, for CG in both bases."""
    _, u_ref = skfem_cantilever(8, load)
    ref_tip = {"gravity": -0.2803787113, "corner": -0.007125884863}[load]
    for basis in ("nodal", "hierarchical"):
        sim = unit_beam(3, basis=basis, tolerance=1e-10, max_iterations=5000)
        if load == "gravity":
            sim.gravity = [0, 0, -9.81]
        else:
            sim.add_force([1, 1, 1], [0, 0, -10.0])
        sim.solve_static()
        tip = sim.probe(np.array([[1.0, 1.0, 1.0]]))[0, 2]
        assert abs(tip / ref_tip - 1) < 1e-6, (basis, tip)


def test_32_cubed_gravity_reference_value():
    sim = unit_beam(5, basis="jacobi", tolerance=1e-10, max_iterations=5000)
    sim.gravity = [0, 0, -9.81]
    sim.solve_static()
    tip = sim.probe(np.array([[1.0, 1.0, 1.0]]))[0, 2]
    assert abs(tip / -0.2863138168 - 1) < 1e-7, tip
