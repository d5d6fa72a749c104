"""Several materials in one body (issue 21.3): a material per label of a label image
(``Simulation(..., regions={label: Material})``, scenes' ``[[region]]``), against
scikit-fem with the same materials element by element."""

import json
import subprocess
import sys

import numpy as np
import pytest

import octoflex as of
from conftest import DATA, ROOT, inclusion_strain

skfem = pytest.importorskip("skfem")

E1, NU1, RHO1 = 3e4, 0.3, 1000.0
E2, NU2, RHO2 = 1.2e5, 0.42, 1500.0
G = [0.0, 0.0, -9.81]


def bar_labels(split_voxels: int, n: int = 16):
    """A bar [0, 1] x [0, 1/4] x [0, 1/4] m as voxels of side 1/n: label 1 below x =
    split_voxels / n, label 2 above, in an image one voxel larger on every side. Returns
    (labels int32 (n + 2, n/4 + 2, n/4 + 2), affine (4, 4))."""
    lab = np.zeros((n + 2, n // 4 + 2, n // 4 + 2), dtype=np.int32)
    lab[1:-1, 1:-1, 1:-1] = 1
    lab[1 + split_voxels:-1, 1:-1, 1:-1] = 2
    return lab, padded_affine(n)


def padded_affine(n: int):
    """Voxels of side 1/n m whose index 1 starts at 0 (voxel centres at (i - 1/2) / n)."""
    affine = np.diag([1.0 / n, 1.0 / n, 1.0 / n, 1.0])
    affine[:3, 3] = -0.5 / n
    return affine


def bar_body(split_voxels: int, max_level: int = 3):
    lab, affine = bar_labels(split_voxels)
    return of.Body.from_labels(lab, affine, max_level=max_level, root=([0, 0, 0], 1.0), smoothing=0)


def two_materials(body, law="linear"):
    m1 = of.Material(young=E1, poisson=NU1, density=RHO1)
    m2 = of.Material(young=E2, poisson=NU2, density=RHO2)
    return of.Simulation(body, m1, law=law, gravity=G, regions={2: m2})


def skfem_two_materials(body, fraction_of_label2, fixed_hi_x):
    """scikit-fem on the active fine cells of ``body``, each element with the fill-weighted
    Lamé parameters and density of the two materials (``fraction_of_label2(ijk)``: the
    fraction of each cell (m, 3 lattice coordinates) in label 2; the rest is label 1), the
    nodes with x <= fixed_hi_x fixed, under gravity. Returns node positions and displacements."""
    from skfem import BilinearForm, Basis, ElementHex0, ElementHex1, ElementVector, LinearForm, MeshHex, asm, condense, solve
    from skfem.helpers import ddot, sym_grad, trace
    from skfem.models.elasticity import lame_parameters

    level = body.max_level
    h, origin, n = body.cell_size(level), np.asarray(body.root[0]), 2 ** level
    grid = MeshHex.init_tensor(*(origin[a] + h * np.arange(n + 1) for a in range(3)))
    low = np.rint((grid.p[:, grid.t].min(axis=1).T - origin) / h).astype(np.int64)
    active = {tuple(c) for c in np.asarray(body.cells(level)).tolist()}
    keep = np.array([tuple(c) in active for c in low.tolist()])
    mesh = grid.restrict(np.flatnonzero(keep))
    basis = Basis(mesh, ElementVector(ElementHex1()), intorder=3)
    f2 = fraction_of_label2(low[keep])
    (l1, m1), (l2, m2) = lame_parameters(E1, NU1), lame_parameters(E2, NU2)
    p0 = basis.with_element(ElementHex0())
    lam, mu, rho = (p0.interpolate((1 - f2) * a + f2 * b) for a, b in ((l1, l2), (m1, m2), (RHO1, RHO2)))

    @BilinearForm
    def stiffness(u, v, w):
        e, ev = sym_grad(u), sym_grad(v)
        return 2 * w.mu * ddot(e, ev) + w.lam * trace(e) * trace(ev)

    @LinearForm
    def weight(v, w):
        return w.rho * (G[0] * v[0] + G[1] * v[1] + G[2] * v[2])

    K, f = asm(stiffness, basis, lam=lam, mu=mu), asm(weight, basis, rho=rho)
    fixed = mesh.p[0] <= fixed_hi_x + 1e-12
    u = solve(*condense(K, f, D=basis.nodal_dofs[:, fixed].ravel()))
    return mesh.p.T, u[basis.nodal_dofs].T


@pytest.mark.parametrize("split", [8, 9], ids=["interface_on_a_cell_face", "interface_inside_cells"])
def test_two_material_bar_equals_scikit_fem(split):
    """The bar of two materials (E, nu and density each) fixed at x = 0 under gravity: the
    nodal field equals scikit-fem's with the same two materials to 1e-8; with the interface
    inside cells, scikit-fem's elements there take the fill-weighted mix (so a wrong mix, a
    wrong weighting of the mass or a cell given one material shows up)."""
    body = bar_body(split)
    h = body.cell_size(3)

    def fraction(ijk):
        # Label 2 is x >= split / 16.
        x0 = ijk[:, 0] * h
        return np.clip((x0 + h - split / 16) / h, 0, 1)

    sim = two_materials(body)
    sim.fix_box([-1, -1, -1], [1e-9, 2, 2])
    sim.solve_static_direct()
    pts, ref = skfem_two_materials(body, fraction, 0.0)
    err = np.linalg.norm(sim.probe(pts) - ref) / np.linalg.norm(ref)
    assert err < 1e-8, err
    # The two materials matter: one material everywhere is far off.
    one = of.Simulation(body, of.Material(young=E1, poisson=NU1, density=RHO1), law="linear", gravity=G)
    one.fix_box([-1, -1, -1], [1e-9, 2, 2])
    one.solve_static_direct()
    assert np.linalg.norm(one.probe(pts) - ref) / np.linalg.norm(ref) > 0.05
    # Each label's mass: its volume times its density.
    assert sim.total_mass() == pytest.approx(1 / 16 * (split / 16 * RHO1 + (1 - split / 16) * RHO2), rel=1e-12)


def test_regions_and_materials_are_readable_and_replaceable():
    body = bar_body(8)
    sim = two_materials(body)
    r = sim.regions
    assert list(r) == [2] and r[2].young == E2 and r[2].poisson == NU2 and r[2].density == RHO2
    m = sim.materials
    assert sorted(m) == [1, 2] and m[1].young == E1 and m[2].young == E2
    sim.gravity = [0, 0, 0]
    sim.fix_box([-1, -1, -1], [1e-9, 2, 2])
    sim.add_force([1.0, 0.125, 0.125], [0, 0, -1.0])
    sim.solve_static_direct()
    stiff = np.abs(sim.displacement).max()
    sim.regions = {}
    assert sim.regions == {} and sim.materials[2].young == E1
    sim.solve_static_direct()
    assert np.abs(sim.displacement).max() > 1.1 * stiff, "the stiff half made the bar stiffer"
    sim.regions = {1: of.Material(young=E2, poisson=NU2, density=RHO2), 2: of.Material(young=E2, poisson=NU2, density=RHO2)}
    sim.solve_static_direct()
    assert np.abs(sim.displacement).max() < stiff


def test_stiff_inclusion_lowers_the_strain_inside_it():
    n = 32
    lab = np.zeros((n + 2,) * 3, dtype=np.int32)
    lab[1:-1, 1:-1, 1:-1] = 1
    lab[11:23, 11:23, 11:23] = 7
    body = of.Body.from_labels(lab, padded_affine(n), max_level=4, root=([0, 0, 0], 1.0), smoothing=0)
    plain, stiff = inclusion_strain(body, None), inclusion_strain(body, {7: of.Material(young=1e6, poisson=0.3)})
    assert plain < 0 and abs(stiff) < 0.2 * abs(plain), (stiff, plain)


@pytest.mark.parametrize("law", ["linear", "corotational", "neo_hookean"])
def test_every_law_steps_and_restores_bit_for_bit(law, tmp_path):
    """A two-material body with cells of both (the interface inside cells) steps with every
    law; a saved state keeps the regions and continues bit for bit."""
    sim = two_materials(bar_body(9), law=law)
    sim.fix_box([-1, -1, -1], [1e-9, 2, 2])
    for _ in range(3):
        sim.step(0.01)
    of.save_state(sim, tmp_path / "s.octoflex")
    back = of.load_state(tmp_path / "s.octoflex")
    assert back.regions[2].young == E2 and back.regions[2].density == RHO2
    assert back.body.labels == [1, 2]
    for _ in range(3):
        sim.step(0.01)
        back.step(0.01)
    assert np.array_equal(sim.displacement, back.displacement)
    assert np.abs(sim.displacement).max() > 0


def test_adaptive_leaves_with_regions():
    sim = of.Simulation(bar_body(9, max_level=4), of.Material(young=E1, poisson=NU1), law="linear", gravity=G,
                        regions={2: of.Material(young=E2, poisson=NU2)}, adaptive=of.AdaptiveParams(min_level=2))
    sim.fix_box([-1, -1, -1], [1e-9, 2, 2])
    sim.solve_static()
    assert len(set(sim.leaves()[0].tolist())) > 1
    assert sim.regions[2].young == E2


@pytest.mark.parametrize("regions, problem", [
    ({9: of.Material()}, "not in the body"),
    ({0: of.Material()}, "not in the body"),
    ({"2": of.Material()}, "label values \\(int\\)"),
    ({True: of.Material()}, "label values \\(int\\)"),
    ({2: 5e4}, "to Material"),
    ({2: of.Material(rayleigh_mass=0.5)}, "damping is the body's"),
])
def test_bad_regions_are_refused(regions, problem):
    with pytest.raises(of.InputError, match=problem):
        of.Simulation(bar_body(8), of.Material(), regions=regions)


def test_regions_need_a_label_image():
    body = of.Body.box_([0, 0, 0], [1, 0.25, 0.25], max_level=3, root=([0, 0, 0], 1.0))
    with pytest.raises(of.InputError, match="label image"):
        of.Simulation(body, of.Material(), regions={1: of.Material()})


def test_liver_gallbladder_example_runs():
    """examples/liver_gallbladder.toml on the real CT segmentation: the gallbladder's region
    applies (it is stiffer than the liver: a press under it moves it less than with one
    material), and the run converges."""
    from octoflex.scene import load

    scene = load(ROOT / "examples" / "liver_gallbladder.toml")
    assert (DATA / "example_seg.nii.gz").exists()
    with pytest.warns(of.OctoflexWarning, match="image border"):
        body = scene.build_body()
    assert sorted(body.labels) == [4, 5]
    sim = scene.build(body)
    assert sorted(sim.regions) == [4] and sim.regions[4].young == 10 * sim.material.young
    info = sim.solve_static()
    assert info["converged"]
    gb = sim.probe(np.array([scene.probes[0][1]]))[0]
    one = scene.build(body)
    one.regions = {}
    one.solve_static()
    gb_one = one.probe(np.array([scene.probes[0][1]]))[0]
    assert abs(gb[2] - gb_one[2]) > 1e-4, (gb, gb_one)


def test_liver_gallbladder_example_simulates_from_the_command_line(tmp_path):
    out = tmp_path / "s.json"
    r = subprocess.run([sys.executable, "-m", "octoflex.cli", "simulate", str(ROOT / "examples" / "liver_gallbladder.toml"), "--json", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    d = json.loads(out.read_text())
    assert d["convergence"]["not_converged"] == 0 and set(d["probes"]) == {"gallbladder", "liver"}
