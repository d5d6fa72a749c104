"""`octoflex bench peers` at a tiny size: every method reaches the 1e-6 error, octoflex's
nodal solution equals scikit-fem's ElementHex1 (the same discretisation), the JSON has
its fields. pyamg and warp rows are only checked where they are importable."""

import importlib.util
import json

import numpy as np
import pytest

pytest.importorskip("skfem")

from octoflex.bench import peers  # noqa: E402
from octoflex.cli import main  # noqa: E402

HAVE_PYAMG = importlib.util.find_spec("pyamg") is not None
HAVE_WARP = importlib.util.find_spec("warp") is not None


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("peers") / "peers.json"
    argv = ["bench", "peers", "--quiet", "--sizes", "4", "--poisson", "0.45", "--shapes", "cube", "beam",
            "--extra-bases", "bpx", "--json", str(out)]
    if not HAVE_WARP:
        argv.append("--no-warp")
    assert main(argv) == 0
    return json.loads(out.read_text())


def test_json_fields(run):
    for key in ("environment", "ladder", "target_error", "target_speedup", "total_seconds", "cases"):
        assert key in run
    assert len(run["cases"]) == 2
    for case in run["cases"]:
        for key in ("shape", "n", "poisson", "dofs", "nodes", "elements", "reference", "skfem_assembly_seconds",
                    "methods", "fastest_peer", "fastest_peer_seconds", "speedup"):
            assert key in case, key
        assert case["n"] == 4 and case["poisson"] == 0.45
        Lx = case["Lx"]
        assert case["elements"] == Lx * 4**3
        assert case["dofs"] == 3 * ((4 * Lx + 1) * 25 - 25)  # free DOFs: the x = 0 face is fixed
        assert case["speedup"] == pytest.approx(case["fastest_peer_seconds"] / case["methods"]["octoflex multigrid"]["seconds"])


def test_every_method_reaches_the_target_error(run):
    expected = {"skfem+spsolve", "octoflex multigrid", "octoflex bpx"}
    if HAVE_PYAMG:
        expected.add("skfem+pyamg")
    for case in run["cases"]:
        methods = case["methods"]
        assert expected <= set(methods)
        for name, r in methods.items():
            if name == "warp+pyamg" and not (HAVE_WARP and HAVE_PYAMG):
                assert r["status"].startswith("skipped")
                continue
            assert r["status"] == "ok", (name, r)
            assert r["error"] <= peers.TARGET_ERROR, (name, r["error"])
            assert r["seconds"] > 0
            for key in ("build_seconds", "setup_seconds", "solve_seconds", "iterations", "tolerance"):
                assert key in r
            if name != "skfem+spsolve":
                assert r["iterations"] >= 1 and r["tolerance"] in peers.LADDER
        assert methods["skfem+spsolve"].get("is_reference")
        assert case["reference"].startswith("skfem+spsolve")


def test_printed_table(run, capsys):
    argv = ["bench", "peers", "--quiet", "--sizes", "2", "--poisson", "0.3", "--shapes", "cube", "--no-warp"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "| shape | n | ν | DOFs | method |" in out
    assert "octoflex multigrid" in out and "skfem+spsolve" in out
    assert "target: no case at n = 32" in out


@pytest.mark.parametrize("shape,nu", [("cube", 0.3), ("beam", 0.45)])
def test_octoflex_equals_scikit_fem(shape, nu):
    """Same discretisation: the direct solutions agree to round-off, node by node."""
    import scipy.sparse.linalg as spla

    n, Lx = 4, peers.SHAPES[shape]
    body, sim = peers.octoflex_sim(Lx, n, nu, "multigrid")
    sim.solve_static_direct()
    mine = sim.displacement
    sk = peers.skfem_system(Lx, n, nu)
    x = spla.spsolve(sk["A"].tocsc(), sk["b"])
    p = peers.permutation_to(peers.lattice_keys(sk["points"], n), peers.lattice_keys(body.node_positions(), n))
    np.testing.assert_allclose(sk["points"][p], body.node_positions(), atol=1e-12)
    theirs = peers.expand(sk["free"], x, sk["ndofs"], sk["nodal_dofs"])[p]
    assert peers.rel_error(mine, theirs) < 1e-10
    # The probe at the tip corner agrees with the mapped nodal value.
    tip = sim.probe(np.array([[float(Lx), 1.0, 1.0]]))[0]
    k = int(np.argmin(np.linalg.norm(body.node_positions() - [Lx, 1, 1], axis=1)))
    np.testing.assert_allclose(tip, theirs[k], rtol=0, atol=1e-9 * np.linalg.norm(theirs[k]))


@pytest.mark.skipif(not (HAVE_WARP and HAVE_PYAMG), reason="warp-lang or pyamg not importable")
def test_warp_matrix_equals_scikit_fem():
    """warp.fem's float64 assembly is the same matrix and load as scikit-fem's."""
    if peers.warp_available() is not None:
        pytest.skip(peers.warp_available())
    n, Lx, nu = 2, 4, 0.45
    w = peers.warp_system(Lx, n, nu)
    sk = peers.skfem_system(Lx, n, nu)
    # Map warp's free DOFs onto skfem's free DOFs through the node positions.
    p = peers.permutation_to(peers.lattice_keys(w["points"], n), peers.lattice_keys(sk["points"], n))
    inv = np.empty_like(p)
    inv[p] = np.arange(len(p))  # warp node -> skfem node
    wfree = w["free"]
    sk_dof = 3 * inv[wfree // 3] + wfree % 3
    order = np.argsort(sk_dof)
    assert np.array_equal(sk_dof[order], sk["free"])
    Aw = w["A"][order][:, order]
    scale = abs(sk["A"]).max()
    assert abs(Aw - sk["A"]).max() < 1e-12 * scale
    np.testing.assert_allclose(w["b"][order], sk["b"], rtol=1e-12, atol=1e-12 * abs(sk["b"]).max())


def test_pick_tolerance():
    res = [1.0, 1e-3, 1e-6, 1e-8, 1e-11]
    err = [1.0, 1e-2, 1e-5, 1e-7, 1e-10]
    assert peers.pick_tolerance(res, err) == pytest.approx(1e-6)  # stops at 1e-8, error 1e-7
    assert peers.pick_tolerance(res, [1.0] * 5) is None
