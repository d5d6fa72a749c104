"""Bad input gets a clear error that says how to fix it; no panic reaches Python."""

import numpy as np
import pytest

import octoflex as of
from octoflex import scene
from octoflex.shapes import icosphere


@pytest.fixture
def cube():
    v = np.array([[(a & 1), (a >> 1) & 1, (a >> 2) & 1] for a in range(8)], float)
    f = np.array([[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4],
                  [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]])
    return v, f


def test_empty_mesh():
    with pytest.raises(of.MeshError, match="empty"):
        of.Body.from_mesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64))


def test_open_mesh(cube):
    v, f = cube
    with pytest.raises(of.MeshError, match="not closed.*close the holes"):
        of.Body.from_mesh(v, f[:-1], repair="none")
    # By default such a mesh is filled by the winding number, and says so.
    with pytest.warns(of.OctoflexWarning, match="3 boundary edges in 1 holes"):
        of.Body.from_mesh(v, f[:-1])


def test_nan_coordinates(cube):
    v, f = cube
    v[2, 1] = np.nan
    with pytest.raises(of.MeshError, match="vertex 2 has a non-finite"):
        of.Body.from_mesh(v, f)


def test_inconsistent_orientation(cube):
    v, f = cube
    f = f.copy()
    f[0] = f[0][[0, 2, 1]]
    with pytest.raises(of.MeshError, match="orient"):
        of.Body.from_mesh(v, f, repair="none")


def test_inverted_mesh_is_flipped(cube):
    v, f = cube
    b = of.Body.from_mesh(v, f[:, [0, 2, 1]], max_level=2)
    assert b.mesh_report()["flipped"] and b.fill_volume(2) == pytest.approx(1.0, rel=5e-3)


def test_bad_index(cube):
    v, f = cube
    f = f.copy()
    f[3, 1] = 99
    with pytest.raises(of.MeshError, match="only 8 vertices"):
        of.Body.from_mesh(v, f)


@pytest.mark.parametrize("kw,match", [
    ({"young": 0.0}, "young"), ({"young": -5.0}, "young"), ({"poisson": 0.5}, "poisson"),
    ({"poisson": -1.0}, "poisson"), ({"density": 0.0}, "density"), ({"rayleigh_mass": -1.0}, "rayleigh"),
    ({"young": float("nan")}, "young"),
])
def test_bad_material(kw, match):
    with pytest.raises(of.MaterialError, match=match):
        of.Material(**kw)


def test_bad_dt_and_too_large_level(cube):
    v, f = cube
    body = of.Body.from_mesh(v, f, max_level=2)
    sim = of.Simulation(body, of.Material())
    for dt in (0.0, -0.01, float("nan")):
        with pytest.raises(of.InputError, match="time step"):
            sim.step(dt)
    with pytest.raises(of.MemoryLimitError, match="lower max_level"):
        of.Body.from_mesh(v, f, max_level=12, memory_limit_gib=1.0)
    with pytest.raises(of.InputError, match="max_level"):
        of.Body.from_mesh(v, f, max_level=40)


def test_fixed_box_selecting_nothing_and_force_outside(cube):
    v, f = cube
    sim = of.Simulation(of.Body.from_mesh(v, f, max_level=2), of.Material())
    with pytest.raises(of.InputError, match="contains no node"):
        sim.fix_box([5, 5, 5], [6, 6, 6])
    assert sim.fix_box([5, 5, 5], [6, 6, 6], allow_empty=True) == 0
    with pytest.raises(of.InputError, match="nearest active cell"):
        sim.add_force([10, 10, 10], [1, 0, 0])
    with pytest.raises(of.InputError, match="axes"):
        sim.fix_box([0, 0, 0], [1, 1, 1], axes="w")


def test_static_solve_of_free_body_is_reported(cube):
    v, f = cube
    sim = of.Simulation(of.Body.from_mesh(v, f, max_level=2), of.Material(), gravity=[0, 0, -9.81], max_iterations=50)
    with pytest.raises(of.SingularSystemError, match="no fixed point"):
        sim.solve_static_direct()
    with pytest.raises(of.SingularSystemError, match="no fixed point"):
        sim.solve_static()


def test_panic_becomes_internal_error():
    with pytest.raises(of.InternalError, match="deliberate panic"):
        of._core._provoke_internal_error()


def test_scene_errors(tmp_path):
    with pytest.raises(of.InputError, match="unknown key material.youngs.*did you mean 'young'"):
        scene.parse('[body]\nbox = { lo = [0,0,0], hi = [1,1,1] }\n[material]\nyoungs = 3\n')
    with pytest.raises(of.InputError, match="exactly one of 'mesh'"):
        scene.parse("[body]\nmax_level = 3\n")
    with pytest.raises(of.InputError, match="run.dt must be > 0"):
        scene.parse('[body]\nbox = { lo = [0,0,0], hi = [1,1,1] }\n[run]\nmode = "dynamic"\ndt = 0\n')
    with pytest.raises(of.InputError, match="solver.basis"):
        scene.parse('[body]\nbox = { lo = [0,0,0], hi = [1,1,1] }\n[solver]\nbasis = "magic"\n')
    with pytest.raises(of.InputError, match="not valid TOML"):
        scene.parse("[body\n")
    with pytest.raises(of.InputError, match="does not exist"):
        scene.load(tmp_path / "missing.toml")
    sc = scene.parse('[body]\nmesh = "nowhere.obj"\n', base_dir=tmp_path)
    with pytest.raises(of.InputError, match="does not exist"):
        sc.build()
    bad = tmp_path / "bad.obj"
    bad.write_text("this is not a mesh\n")
    sc = scene.parse(f'[body]\nmesh = "{bad.name}"\n', base_dir=tmp_path)
    with pytest.raises(of.OctoflexError):
        sc.build()


def test_scene_multigrid_keys():
    base = '[body]\nbox = { lo = [0,0,0], hi = [1,1,1] }\nmax_level = 2\n[[fixed]]\nlo = [-1,-1,-1]\nhi = [0,2,2]\n'
    sim = scene.parse(base + '[material]\nlaw = "linear"\n[solver]\nbasis = "multigrid"\ncoarse_max_dofs = 30\nsmoother_degree = 3\n').build()
    assert sim.basis == "multigrid"
    sim.gravity = [0, 0, -9.81]
    assert sim.solve_static()["iterations"] <= 10
    with pytest.raises(of.InputError, match="smoothing_range"):
        scene.parse(base + '[solver]\nsmoothing_range = 1.5\n')
    with pytest.raises(of.InputError, match="coarse_max_dof"):
        scene.parse(base + '[solver]\ncoarse_max_dof = 30\n')


def test_first_coarse_cycles_setting():
    base = '[body]\nbox = { lo = [0,0,0], hi = [1,1,1] }\nmax_level = 4\n[[fixed]]\nlo = [-1,-1,-1]\nhi = [0.1,2,2]\n'
    iterations = {}
    for cycles in (1, 2):
        sim = scene.parse(base + f'[solver]\nbasis = "multigrid"\ncoarse_max_dofs = 100\nfirst_coarse_cycles = {cycles}\ntolerance = 1e-10\n').build()
        sim.gravity = [0, 0, -9.81]
        iterations[cycles] = sim.solve_static()["iterations"]
    # The W-cycle on the first coarse level (the default) needs fewer iterations.
    assert iterations[2] < iterations[1], iterations
    with pytest.raises(of.InputError, match="first_coarse_cycles"):
        scene.parse(base + '[solver]\nfirst_coarse_cycles = 3\n')
    sim = scene.parse(base).build()
    with pytest.raises(of.InputError, match="first_coarse_cycles"):
        sim.set_multigrid(first_coarse_cycles=3)
    sim.set_multigrid(first_coarse_cycles=1)
    sim.set_multigrid(first_coarse_cycles=0)


def test_local_smoothing_strain_setting():
    """The corotated multigrid's local smoothing threshold: a scene key and a
    `set_multigrid` argument, validated (>= 0, inf allowed), and wired: with a fixed CG
    budget the steps differ between local steps on every node (0) and none (inf)."""
    base = ('[body]\nbox = { lo = [0,0,0], hi = [1,0.25,0.25] }\nmax_level = 4\n[[fixed]]\nlo = [-1,-1,-1]\nhi = [0.05,2,2]\n'
            '[material]\nyoung = 2e3\npoisson = 0.4\nrayleigh_mass = 0.1\nlaw = "corotational"\n'
            '[solver]\nbasis = "multigrid"\ncoarse_max_dofs = 100\nmax_iterations = 2\ntolerance = 0\n')
    for bad in ("-0.1", '"a"', "nan"):
        with pytest.raises(of.InputError, match="local_smoothing_strain"):
            scene.parse(base + f"local_smoothing_strain = {bad}\n")
    v = {}
    for t in ("0.0", "inf"):
        sim = scene.parse(base + f"local_smoothing_strain = {t}\n").build()
        sim.gravity = [0, 0, -9.81]
        for _ in range(4):
            info = sim.step(0.01)
        assert np.all(np.isfinite(sim.velocity)) and info["iterations"] == 2
        v[t] = np.array(sim.velocity)
    assert not np.array_equal(v["0.0"], v["inf"])
    sim = scene.parse(base).build()
    for bad in (-1.0, float("nan")):
        with pytest.raises(of.InputError, match="local_smoothing_strain"):
            sim.set_multigrid(local_smoothing_strain=bad)
    sim.set_multigrid(local_smoothing_strain=float("inf"))
    sim.set_multigrid(local_smoothing_strain=0.7)


def test_warm_start_history_setting():
    """The CG start from the last steps' velocity changes: a scene key and a property,
    validated; a tighter start means fewer iterations to the same tolerance."""
    base = ('[body]\nbox = { lo = [0,0,0], hi = [1,0.4,0.4] }\nmax_level = 4\n[[fixed]]\nlo = [-1,-1,-1]\nhi = [0.1,2,2]\n'
            '[material]\nlaw = "linear"\nyoung = 1e4\npoisson = 0.4\nrayleigh_mass = 0.1\n')
    iterations = {}
    for k in (0, 2):
        sim = scene.parse(base + f'[solver]\nbasis = "multigrid"\ntolerance = 1e-6\nwarm_start_history = {k}\n').build()
        assert sim.warm_start_history == k
        sim.gravity = [0, 0, -9.81]
        iterations[k] = sum(sim.step(0.01)["iterations"] for _ in range(20))
    assert iterations[2] < iterations[0], iterations
    with pytest.raises(of.InputError, match="warm_start_history"):
        scene.parse(base + '[solver]\nwarm_start_history = 9\n')
    sim = scene.parse(base).build()
    assert sim.warm_start_history == 2, "the default"
    with pytest.raises(of.InputError, match="warm_start_history"):
        sim.warm_start_history = 9
    sim.warm_start_history = 0
    assert sim.warm_start_history == 0
