"""Scenes of several bodies (``[[body]]`` tables) stepped together in one World by
``octoflex simulate``: parsing (each body's tables, the shared obstacles, the world's
friction), the refusals (duplicate names, ``[body]`` mixed with ``[[body]]``, an unknown
body named by a pair, bodies that start inside each other), the end-to-end run of
examples/two_blocks.toml (the blocks rest on each other without passing through, the
per-body JSON and series), and friction between bodies from Python."""

from __future__ import annotations

import json

import numpy as np
import pytest

import octoflex as of
from conftest import ROOT
from octoflex import scene
from octoflex.cli import main

TWO = (ROOT / "examples" / "two_blocks.toml").read_text()


def test_two_blocks_parse_into_a_scene_per_body():
    sc = scene.parse(TWO, base_dir=ROOT / "examples", name="two")
    assert sc.name == "two_blocks"
    assert [n for n, _ in sc.bodies] == ["base", "top"]
    base, top = (s for _, s in sc.bodies)
    # Each body's scene: its own keys and tables, the shared floor, the top level's gravity and run.
    assert base.data["body"]["box"] == {"lo": [0, 0, 0], "hi": [0.1, 0.1, 0.1]}
    assert base.data["material"]["young"] == 2e4 and base.probes == [("top_centre", [0.05, 0.05, 0.1])]
    assert top.probes == [] and [o["name"] for o in top.data["obstacle"]] == ["floor"]
    assert base.data["gravity"] == top.data["gravity"] == [0, 0, -9.81]
    assert top.run["mode"] == "dynamic"
    with pytest.raises(of.InputError, match="builds a World"):
        sc.build()
    world, sims = sc.build_world()
    assert len(world) == 2 and world.bodies[0] is sims[0]
    assert world.friction(0, 1) == pytest.approx(0.4)
    assert sims[0].gravity == [0, 0, -9.81] and list(sims[1].contacts()) == ["floor"]


def test_body_tables_solver_defaults_and_pair_friction():
    text = TWO.replace("[world]                     # contact between the bodies\nfriction = 0.4",
                       "[solver]\ntolerance = 1e-6\nmax_iterations = 300\n\n[world]\nfriction = 0.1\nmax_iterations = 20\n\n"
                       "[[world.pair]]\nbodies = [\"top\", \"base\"]\nfriction = 0.7")
    text = text.replace("size = 0.06 }\n", "size = 0.06 }\nsolver = { max_iterations = 80 }\n")
    text = text.replace("\n[[obstacle]]", '[[body.fixed]]\nlo = [0, 0, 0.15]\nhi = [1, 1, 1]\naxes = "z"\n'
                        '[[body.obstacle]]\nname = "tool"\nshape = "sphere"\ncenter = [0.05, 0.05, 0.3]\nradius = 0.01\n\n[[obstacle]]')
    sc = scene.parse(text, base_dir=ROOT / "examples")
    (_, base), (_, top) = sc.bodies
    assert base.data["solver"] == {"tolerance": 1e-6, "max_iterations": 300}
    assert top.data["solver"] == {"tolerance": 1e-6, "max_iterations": 80}
    assert [o["name"] for o in top.data["obstacle"]] == ["floor", "tool"] and "fixed" in top.data and "fixed" not in base.data
    world, (a, b) = sc.build_world()
    assert world.friction(0, 1) == pytest.approx(0.7) and world.friction(1, 0) == pytest.approx(0.7)
    assert a.max_iterations == 300 and b.max_iterations == 80 and list(b.contacts()) == ["floor", "tool"]
    assert b.fixed_mask()[:, 2].any() and not a.fixed_mask().any()


@pytest.mark.parametrize("edit, message", [
    (lambda t: t.replace('name = "top"', 'name = "base"'), r"body\[1\]: there is already a body named 'base' \(body\[0\]\)"),
    (lambda t: t + '\n[body]\nmesh = "x.obj"\n', r"both a \[body\] table and \[\[body\]\] tables.*write the \[body\] as a \[\[body\]\]"),
    (lambda t: t + '\n[[world.pair]]\nbodies = ["base", "tpo"]\nfriction = 0.5\n', r"world.pair\[0\].bodies names 'tpo', which is no \[\[body\]\] \(did you mean 'top'\?\)"),
    (lambda t: t + '\n[[world.pair]]\nbodies = ["base", "base"]\nfriction = 0.5\n', r"names 'base' twice"),
    (lambda t: t + '\n[[world.pair]]\nbodies = ["base", "top"]\nfriction = -0.5\n', r"world.pair\[0\].friction must be a finite number >= 0"),
    (lambda t: t.replace("friction = 0.4", "friction = -1"), r"world.friction must be a finite number >= 0"),
    (lambda t: t.replace("friction = 0.4", "frict = 1"), r"unknown key world.frict \(did you mean 'friction'\?\)"),
    (lambda t: t.replace('mode = "dynamic"', 'mode = "static"'), r"set run.mode = \"dynamic\""),
    (lambda t: t.replace('name = "top"\n', ''), r"body\[1\] has no name"),
    (lambda t: t.replace('name = "top"', 'name = "a b"'), r"body\[1\].name must be"),
    (lambda t: "[material]\nyoung = 1e4\n" + t, r"material: in a scene of several \[\[body\]\] tables each body has its own: write it as \[body.material\]"),
    (lambda t: t.replace("max_level = 2\nroot = { origin = [0.025", "max_level = 2\nmax_levle = 3\nroot = { origin = [0.025"),
     r"unknown key body\[1\].max_levle \(did you mean 'max_level'\?\)"),
    (lambda t: t.replace('[[body.probe]]\nname = "top_centre"\npoint', '[[body.probe]]\nname = "top_centre"\npt'), r"body\[0\] \('base'\): unknown key probe\[0\].pt"),
    (lambda t: t.replace("young = 2e4\npoisson = 0.3\ndensity = 1000\nrayleigh_mass = 2.0\nrayleigh_stiffness = 0.01\n\n[[obstacle]]",
                         "young = 2e4\nlaw = \"plastic\"\n\n[[obstacle]]"), r"body\[1\] \('top'\): material.law must be one of"),
])
def test_bad_body_tables_are_refused_with_the_fix(edit, message):
    with pytest.raises(of.InputError, match=message):
        scene.parse(edit(TWO), base_dir=ROOT / "examples")


def test_bodies_that_start_inside_each_other_are_refused_by_name():
    text = TWO.replace("lo = [0.025, 0.015, 0.101], hi = [0.085, 0.075, 0.161]", "lo = [0.025, 0.015, 0.05], hi = [0.085, 0.075, 0.11]")
    text = text.replace("origin = [0.025, 0.015, 0.101]", "origin = [0.025, 0.015, 0.05]")
    sc = scene.parse(text, base_dir=ROOT / "examples")
    with pytest.raises(of.InputError, match=r"bodies 1 and 0 start interpenetrating.*move the bodies apart.*body 0 is 'base', body 1 is 'top'"):
        sc.build_world()


def test_a_single_body_scene_is_unchanged():
    sc = scene.load(ROOT / "examples" / "beam_dynamic.toml")
    assert sc.bodies == [] and isinstance(sc.build(), of.Simulation)
    with pytest.raises(of.InputError, match=r"needs a \[body\] table.*several bodies are \[\[body\]\] tables"):
        scene.parse("[run]\nmode = \"static\"\n")


def test_two_blocks_rest_on_each_other_without_passing_through(tmp_path):
    out = tmp_path / "run.json"
    assert main(["simulate", str(ROOT / "examples" / "two_blocks.toml"), "--json", str(out), "--out", str(tmp_path / "o")]) == 0
    d = json.loads(out.read_text())
    assert list(d["bodies"]) == ["base", "top"] and d["dofs"] == sum(b["dofs"] for b in d["bodies"].values())
    assert d["run"]["done"] == 60 and d["convergence"]["not_converged"] == 0
    touched = 0
    for s in d["steps"]:
        (p,) = s["world"]["pairs"]
        assert (p["a"], p["b"]) == ("base", "top")
        assert p["max_penetration"] <= s["world"]["tolerance"], s["world"]
        touched += p["points"] > 0
        assert set(s["bodies"]) == {"base", "top"}
        for b in s["bodies"].values():
            assert b["converged"] and b["cg_iterations"] >= 0 and b["displacement"]["max"] >= b["displacement"]["mean"] >= 0
    assert touched > 40
    last = d["steps"][-1]
    assert sum(not s["world"]["converged"] for s in d["steps"]) <= 3
    # At rest: the base carries the top block's weight (the force on the base points down),
    # the floor both weights; the top block never touches the floor.
    g = 9.81
    m_top, m_base = 1000 * 0.06 ** 3, 1000 * 0.1 ** 3
    force = np.asarray(last["world"]["pairs"][0]["force"])
    assert abs(-force[2] / (m_top * g) - 1) < 0.02, force
    assert abs(last["bodies"]["base"]["contacts"]["floor"]["force"][2] / ((m_top + m_base) * g) - 1) < 0.02
    assert all(s["bodies"]["top"]["contacts"]["floor"]["points"] == 0 for s in d["steps"])
    # Friction 0.4 and a square contact: the top block sticks.
    assert last["world"]["pairs"][0]["sticking"] == last["world"]["pairs"][0]["points"] > 0
    # The top block fell onto the base (1 mm) and squeezes it: it moved down by a few mm.
    assert 0.001 < last["bodies"]["top"]["displacement"]["mean"] < 0.02
    assert len(d["probes"]["base"]["top_centre"]) == 60 and d["probes"]["base"]["top_centre"][-1][2] < 0
    for name in ("two_blocks_base", "two_blocks_top"):
        assert (tmp_path / "o" / f"{name}.pvd").exists()
        assert len(list((tmp_path / "o").glob(f"{name}_*.vtu"))) == 7


def test_render_and_view_refuse_several_bodies(tmp_path, capsys):
    assert main(["simulate", str(ROOT / "examples" / "two_blocks.toml"), "--render", str(tmp_path / "x.gif")]) == 2
    assert "--render draws one body" in capsys.readouterr().err


def test_world_friction_from_python():
    def block(lo, side):
        body = of.Body.box_(lo, [c + side for c in lo], max_level=2, root=(lo, side))
        return of.Simulation(body, of.Material(young=2e4, density=1000.0), gravity=[0, 0, -9.81])

    a, b = block([0, 0, 0], 0.1), block([0.3, 0, 0], 0.1)
    w = of.World([a, b], friction=0.25)
    assert w.friction(0, 1) == pytest.approx(0.25)
    w.set_friction(0.5, 1, 0)
    assert w.friction(0, 1) == pytest.approx(0.5)
    w.set_friction(0.1)          # the default of the other pairs; this pair keeps its own
    assert w.friction(0, 1) == pytest.approx(0.5)
    w.set_contact(stiffness_factor=0.3)
    assert w.friction(0, 1) == pytest.approx(0.5)
    with pytest.raises(of.InputError, match="friction must be a finite number >= 0"):
        of.World([block([0, 0, 0], 0.1)], friction=-0.1)
    with pytest.raises(of.InputError, match="friction must be a finite number >= 0"):
        w.set_friction(float("nan"), 0, 1)
    with pytest.raises(of.InputError, match="no body 2"):
        w.set_friction(0.3, 0, 2)
    with pytest.raises(of.InputError, match="two different bodies"):
        w.set_friction(0.3, 1, 1)
    with pytest.raises(of.InputError, match="both bodies a and b"):
        w.set_friction(0.3, 0)


@pytest.mark.parametrize("mu, held", [(0.6, True), (0.1, False)])
def test_scene_friction_holds_the_block_or_lets_it_slide(mu, held):
    """Gravity tilted by 20 degrees (tan = 0.364), the base held whole (a rigid incline):
    the scene's [world] friction reaches the World."""
    text = TWO.replace("gravity = [0, 0, -9.81]", "gravity = [3.355, 0, -9.218]").replace("friction = 0.4", f"friction = {mu}")
    text = text.replace("[[body.probe]]", "[[body.fixed]]\nlo = [-1, -1, -1]\nhi = [1, 1, 1]\n\n[[body.probe]]")
    world, (base, top) = scene.parse(text, base_dir=ROOT / "examples").build_world()
    for _ in range(30):
        world.step(0.01)
    dx = top.deformed_surface()[:, 0].mean() - top.body.surface_vertices[:, 0].mean()
    # Held: the fall's 1 mm and the shear (1.4 mm); sliding: 0.5 (g sin - mu g cos) t^2 = 0.11 m.
    assert (dx < 3e-3) if held else (dx > 0.05), dx
