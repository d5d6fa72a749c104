"""Contact with rigid obstacles from Python: the binding, scenes' [[obstacle]] tables and the
`simulate --json` contacts, the tool force and the haptic model."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest

import octoflex as of
from octoflex import scene


def cube_sim(level=3, law="corotational", **kw):
    body = of.Body.box_([0, 0, 0], [0.1, 0.1, 0.1], max_level=level)
    mat = of.Material(young=2e4, poisson=0.3, density=1000.0, rayleigh_mass=2.0, rayleigh_stiffness=0.01)
    return of.Simulation(body, mat, law=law, gravity=[0, 0, -9.81], **kw)


def test_cube_on_a_floor_carries_its_weight():
    sim = cube_sim()
    sim.add_obstacle("floor", "plane", point=[0, 0, -0.001], normal=[0, 0, 1], friction=0.3)
    for _ in range(80):
        sim.step(0.01)
    c = sim.contacts()["floor"]
    weight = sim.total_mass() * 9.81
    assert c["points"] > 0
    assert abs(c["force"][2] / weight - 1) < 0.01, c
    assert c["max_penetration"] <= sim.contact_info()["tolerance"]
    # The tool force is the body's force on the obstacle.
    assert np.allclose(sim.tool_force("floor"), -np.asarray(c["force"]))


def test_receding_tool_lets_go():
    sim = cube_sim(law="linear")
    sim.gravity = [0, 0, 0]
    sim.fix_box([-1, -1, -1], [1, 1, 0.001])
    sim.add_obstacle("tool", "sphere", center=[0.05, 0.05, 0.13], radius=0.03, motion="driven")
    z = 0.13
    for _ in range(5):  # press 5 mm
        z -= 1e-3
        sim.set_obstacle_pose("tool", [0.05, 0.05, z])
        sim.step(0.01)
    pressed = sim.contacts()["tool"]
    assert pressed["points"] > 0 and pressed["force"][2] < 0
    for _ in range(3):  # pull back 3 cm: faster than the surface can follow
        z += 5e-3
        sim.set_obstacle_pose("tool", [0.05, 0.05, z])
        sim.step(0.01)
        f = sim.contacts()["tool"]["force"]
        assert f[2] <= 1e-12, f"the tool pulls the surface: {f}"
    assert sim.contacts()["tool"]["points"] == 0


def test_haptic_model_matches_the_step_and_runs_in_a_device_thread():
    sim = cube_sim(law="linear")
    sim.gravity = [0, 0, 0]
    sim.fix_box([-1, -1, -1], [1, 1, 0.001])
    sim.set_contact(haptics=True)
    sim.add_obstacle("tool", "sphere", center=[0.05, 0.05, 0.13], radius=0.03, motion="driven")
    z = 0.13
    for _ in range(4):
        z -= 1e-3
        sim.set_obstacle_pose("tool", [0.05, 0.05, z])
        sim.step(0.01)
    for _ in range(20):  # at rest under the held tool
        sim.step(0.01)
    model = sim.haptic_model("tool")
    assert np.allclose(model.force([0.05, 0.05, z]), sim.tool_force("tool"), rtol=2e-2, atol=1e-9)
    # A 0.2 mm deeper pose: the model's force against the next (quasi-static) steps'.
    predicted = np.array(model.force([0.05, 0.05, z - 2e-4]))
    sim.set_obstacle_pose("tool", [0.05, 0.05, z - 2e-4])
    for _ in range(20):
        sim.step(0.01)
    full = np.array(sim.tool_force("tool"))
    assert predicted[2] > model.force([0.05, 0.05, z])[2]
    # (The model holds the step's compliance, with inertia; the steps settle statically.)
    assert abs(predicted[2] - full[2]) < 0.35 * abs(full[2]), (predicted, full)
    # The device loop: force updates in one thread while another steps.
    calls = []
    stop = threading.Event()

    def device():
        while not stop.is_set():
            calls.append(model.force([0.05, 0.05, z]))

    t = threading.Thread(target=device)
    t.start()
    t0 = time.perf_counter()
    for _ in range(5):
        sim.step(0.01)
    stop.set()
    t.join()
    assert len(calls) / (time.perf_counter() - t0) > 1000, f"{len(calls)} haptic updates"


def test_every_shape_and_keyframes_from_python():
    v = np.array([[(a & 1), (a >> 1) & 1, (a >> 2) & 1] for a in range(8)], float) * 0.02 + [0.04, 0.04, 0.101]
    f = np.array([[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4],
                  [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]], dtype=np.int64)
    shapes = {
        "capsule": dict(a=[0.02, 0.05, 0.121], b=[0.08, 0.05, 0.121], radius=0.02),
        "box": dict(lo=[0.04, 0.04, 0.1005], hi=[0.06, 0.06, 0.12]),
        "mesh": dict(vertices=v, triangles=f),
    }
    for name, params in shapes.items():
        sim = cube_sim(law="linear")
        sim.gravity = [0, 0, 0]
        sim.fix_box([-1, -1, -1], [1, 1, 0.001])
        ref = {"capsule": [0.05, 0.05, 0.121], "box": [0.05, 0.05, 0.11025], "mesh": [0.05, 0.05, 0.111]}[name]
        frames = [[0.0, *ref], [0.05, ref[0], ref[1], ref[2] - 0.004]]
        sim.add_obstacle(name, name, motion=frames, **params)
        for _ in range(6):
            sim.step(0.01)
        c = sim.contacts()[name]
        assert c["points"] > 0 and c["force"][2] < 0, (name, c)
        assert c["max_penetration"] <= sim.contact_info()["tolerance"], (name, c)


def test_scene_obstacles_and_simulate_json(tmp_path):
    text = """
gravity = [0, 0, -9.81]
[body]
box = { lo = [0, 0, 0], hi = [0.1, 0.1, 0.1] }
max_level = 3
[material]
young = 2e4
density = 1000
rayleigh_mass = 2.0
rayleigh_stiffness = 0.01
[run]
mode = "dynamic"
dt = 0.01
steps = 40
[[obstacle]]
name = "floor"
shape = "plane"
point = [0, 0, -0.001]
normal = [0, 0, 1]
friction = 0.2
[[obstacle]]
name = "tool"
shape = "sphere"
center = [0.05, 0.05, 0.14]
radius = 0.03
motion = [[0.0, 0.05, 0.05, 0.14], [0.4, 0.05, 0.05, 0.124]]
"""
    p = tmp_path / "s.toml"
    p.write_text(text)
    from octoflex.cli import main

    out = tmp_path / "out.json"
    assert main(["simulate", str(p), "--json", str(out)]) == 0
    steps = json.loads(out.read_text())["steps"]
    last = steps[-1]["contacts"]
    assert set(last) == {"floor", "tool"}
    assert last["floor"]["points"] > 0 and last["floor"]["force"][2] > 0
    assert last["tool"]["points"] > 0 and last["tool"]["force"][2] < 0
    for k in ("points", "force", "max_penetration"):
        assert k in last["tool"]
    # The floor carries the weight and the tool's push (the tool still moving down).
    assert last["floor"]["force"][2] > -last["tool"]["force"][2]
    assert set(scene.load(p).build().contacts()) == {"floor", "tool"}


def test_bench_contact_checks_what_it_prints(tmp_path, capsys):
    """The benchmark's rows at a small level: the constraint solve holds the tolerance, the
    penalty comparison penetrates deeper, the free step is the reference, and the haptic
    model's force for a 0.5 mm move is close to the next full step's."""
    from octoflex.cli import main

    out = tmp_path / "c.json"
    assert main(["bench", "contact", "--level", "4", "--hold", "3", "--json", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "a step with the tool held costs" in text and "no tool" in text
    rows = json.loads(out.read_text())
    al, pen, free = rows["augmented_lagrangian"], rows["penalty"], rows["no tool"]
    assert al["converged"] and al["max_penetration"] <= al["tolerance"]
    assert pen["max_penetration"] > 2 * al["max_penetration"]
    assert al["points"] > 0 and free["points"] == 0 and free["cg_iterations"] > 0
    assert 0.5 < np.linalg.norm(al["tool_force"]) < 2.0  # about the 1 cm press of the liver (N)
    assert al["relative_error"] < 0.05 and al["haptic_hz"] > 0
