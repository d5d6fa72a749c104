"""The viewer's tool mode (octoflex.viewer_tool): headless Chromium drags the green tool
sphere into the body through viser's own drag events; the contact force appears, points
away from the organ, the body deforms, and the force returns to zero after the tool is
moved away. Also without a browser: the per-step clamp the contact solver needs, the GUI
mode switch, scene obstacles drawn, the capsule, and the command line."""

import io
import time

import numpy as np
import pytest
from test_viewer import _body_pixels, _browser_page, _chromium, _free_port, _wait, _wait_sim

from conftest import ROOT


def _shot(page) -> bytes:
    """A screenshot, with time for a software-rendering browser on a loaded machine."""
    return page.screenshot(timeout=120_000)


def _tool_pixels(png: bytes, width: int) -> np.ndarray:
    """(y, x) of the tool's green pixels, left of the GUI panel."""
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    mask = (g > r + 40) & (g > b + 30) & (g > 80)
    mask[:, int(0.62 * width):] = False
    return np.argwhere(mask)


def _arrow_pixels(png: bytes, width: int) -> int:
    """The number of the force arrow's magenta pixels, left of the GUI panel."""
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    mask = (r > g + 60) & (b > g + 60)
    mask[:, int(0.62 * width):] = False
    return int(mask.sum())


def _away_from_body(viewer, s) -> float:
    """cos of the angle between the force on the tool and the direction from the nearest
    deformed surface vertex to the tool's reference point."""
    t = s["tool"]
    p, f = np.asarray(t["position"]), np.asarray(t["force"])
    surf = viewer._surface
    n = p - surf[int(np.argmin(np.linalg.norm(surf - p, axis=1)))]
    return float(f @ n / max(np.linalg.norm(f) * np.linalg.norm(n), 1e-300))


@pytest.mark.timeout(900, method="thread")  # browser start, drawing and the waits add up on a loaded machine
def test_browser_tool_presses_the_body_and_the_force_comes_and_goes():
    exe = _chromium()
    pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    pytest.importorskip("viser")
    from octoflex.viewer import Viewer, demo_viewer_simulation

    viewer = Viewer(demo_viewer_simulation(max_level=3, gravity=False), port=_free_port(), tool="sphere").start()
    width, height = 1000, 700
    try:
        s0 = viewer.status()
        assert s0["tool"]["enabled"] and s0["tool"]["floor"], "tool mode adds the tool and the floor"
        with _browser_page(viewer, exe, width, height) as page:
            _wait(lambda: len(_body_pixels(_shot(page), width)) > 2000, 60, "the body to be drawn")
            pix = _wait(lambda: (lambda q: q if len(q) > 100 else None)(_tool_pixels(_shot(page), width)),
                        60, "the tool to be drawn (green pixels above the body)")
            arrow_before = _arrow_pixels(_shot(page), width)
            y, x = (int(v) for v in np.median(pix, axis=0))
            page.mouse.move(x, y)
            page.mouse.down()
            start = np.asarray(viewer.status()["tool"]["position"])
            # Down the screen in 6 px moves, each waited on (the drag update reaching the
            # viewer moves the tool's target), until the tool touches the body.
            pressed = None
            for k in range(1, 80):
                before = np.asarray(viewer.status()["tool"]["target"])
                page.mouse.move(x, y + 6 * k)
                if k < 4:
                    time.sleep(0.05)
                    continue
                _wait(lambda: viewer.status()["tool"]["dragging"], 30, "the press to become a drag of the tool")
                _wait(lambda b=before: np.linalg.norm(np.asarray(viewer.status()["tool"]["target"]) - b) > 1e-9 or None,
                      30, "the drag update of this move to reach the tool's target")
                s = viewer.status()
                if s["tool"]["points"] > 0:
                    pressed = k
                    break
                target = np.asarray(s["tool"]["target"])
                if np.linalg.norm(target - np.asarray(s["tool"]["position"])) > viewer.tools.h:
                    # The tool lags the pointer (at most half a cell per step near the
                    # body): let it catch up before moving further.
                    _wait_sim(viewer, lambda s, t=target: np.linalg.norm(t - np.asarray(s["tool"]["position"])) < viewer.tools.h
                              or s["tool"]["points"] > 0, 2.0, "the tool to follow the pointer")
            assert pressed is not None, f"the tool never touched the body; last status {viewer.status()['tool']}"
            # Press further: 5 more moves, then the force builds up.
            for k in range(pressed + 1, pressed + 6):
                page.mouse.move(x, y + 6 * k)
                time.sleep(0.05)
            radius = viewer.tools.geometry.radius

            def pressing(s):
                t = s["tool"]
                return s if t["force_norm"] > 1e-3 and t["points"] > 0 and s["max_displacement"] > 0.1 * radius else None

            s = _wait_sim(viewer, pressing, 2.0, "a contact force and a deformed body")
            assert s["error"] == "", s["error"]
            assert _away_from_body(viewer, s) > 0.5, f"the force on the tool should point away from the organ: {s['tool']}"
            assert s["tool"]["force"][2] > 0, "pressed from above, the body pushes the tool up"
            assert "tool force" in viewer._stats_markdown() and " N**" in viewer._stats_markdown()
            _wait(lambda: viewer.tools.handles["arrow"].visible, 30, "the force arrow to be shown")
            _wait(lambda: _arrow_pixels(_shot(page), width) > arrow_before + 30, 60, "the magenta force arrow to be drawn")
            # Back up past the start: the tool leaves the body, the force returns to 0.
            for k in range(pressed + 5, -12, -1):
                page.mouse.move(x, y + 6 * k)
                time.sleep(0.03)
            _wait(lambda: viewer.status()["tool"]["target"][2] > start[2], 30, "the target to go back above the start")
            _wait_sim(viewer, lambda s: s["tool"]["points"] == 0 and s["tool"]["force_norm"] == 0.0, 3.0,
                      "the force to return to zero after moving away")
            page.mouse.up()
            _wait(lambda: not viewer.status()["tool"]["dragging"], 30, "the release")
            _wait(lambda: not viewer.tools.handles["arrow"].visible, 30, "the arrow to disappear")
        assert viewer.status()["error"] == "", viewer.status()["error"]
    finally:
        viewer.close()


def _stepper(sim, **kw):
    """A Viewer stepped by hand (no server, no threads)."""
    from octoflex.viewer import Viewer

    return Viewer(sim, **kw)


@pytest.mark.parametrize("shape", ["sphere", "capsule"])
def test_tool_steps_no_more_than_the_contact_solver_accepts(shape):
    """A target deep inside the body: the tool moves at most half a fine cell per step near
    the body (the core refuses more than a cell), faster far from it, and presses; moved
    away, the force is zero again."""
    pytest.importorskip("viser")
    from octoflex.viewer import demo_viewer_simulation

    v = _stepper(demo_viewer_simulation(max_level=3, gravity=False), tool=shape)
    t = v.tools
    h = t.h
    start = t.position.copy()
    t.move(start - t.up * 0.08)          # far into the body (its top is ~3 cm below the tool)
    moves, prev = [], start
    for _ in range(60):
        near = float(t.geometry.distance(v._surface, t.position).min()) < 2 * h
        v._step()
        assert v._stats.error == "", v._stats.error
        moves.append((float(np.linalg.norm(t.position - prev)), near))
        prev = t.position.copy()
    assert max(m for m, near in moves if near) <= 0.5 * h + 1e-12
    assert max(m for m, _ in moves) > 0.5 * h, "far from the body the tool may move faster"
    s = v.status()["tool"]
    assert s["points"] > 0 and s["force"][2] > 0.1, s
    assert np.allclose(s["force"], v.sim.tool_force(t.tool_name))
    t.move(start)
    for _ in range(60):
        v._step()
    s = v.status()["tool"]
    assert s["points"] == 0 and s["force_norm"] == 0.0, s


def test_tool_mode_switch_floor_and_radius():
    pytest.importorskip("viser")
    from octoflex.viewer import demo_viewer_simulation

    from octoflex import InputError

    v = _stepper(demo_viewer_simulation(max_level=3, gravity=False))
    t = v.tools
    assert not t.enabled and not t.installed and not t.floor_installed, "drag mode: no tool, no floor by default"
    assert set(v.sim.contacts()) == set()
    t.sim_set_mode(True)
    t.sim_set_floor(True)
    assert set(v.sim.contacts()) == {"tool", "floor"}
    r0 = t.geometry.radius
    assert r0 == pytest.approx(0.08 * v.size)
    t.sim_set_shape("capsule", 0.5 * r0)
    assert t.geometry.shape == "capsule" and t.geometry.radius == 0.5 * r0
    assert abs(t.geometry.axis @ t.up) < 1e-12, "the capsule lies horizontally"
    t.position = v.center.copy()        # inside the body: a big sphere there would start deep inside
    t.sim_set_shape("sphere", 0.4 * v.size)
    assert t.installed and np.allclose(t.position, t.home_position()), "re-added above the body instead"
    t.sim_set_mode(False)
    assert set(v.sim.contacts()) == {"floor"}
    with pytest.raises(InputError, match="tool must be one of"):
        _stepper(demo_viewer_simulation(max_level=2), tool="cone")
    with pytest.raises(InputError, match="radius"):
        _stepper(demo_viewer_simulation(max_level=2), tool="sphere", tool_radius=-1.0)


def test_gui_tool_folder_switches_mode_shape_and_floor():
    """The "Tool" folder's controls (set from the server side, which runs the same
    callbacks as a browser's change) go through the simulation thread."""
    pytest.importorskip("viser")
    from octoflex.viewer import Viewer, demo_viewer_simulation

    v = Viewer(demo_viewer_simulation(max_level=2, gravity=False), port=_free_port()).start()
    try:
        gui, t = v.tools.gui, v.tools
        assert gui["mode"].value == "drag" and not t.handles["tool"].visible
        gui["mode"].value = "tool"
        _wait(lambda: t.installed, 30, "the tool to be added")
        _wait(lambda: t.handles["tool"].visible, 30, "the tool to be drawn")
        gui["shape"].value = "capsule"
        _wait(lambda: t.geometry.shape == "capsule" and not v._tool_mesh_stale, 30, "the capsule to be drawn")
        gui["floor"].value = True
        _wait(lambda: t.floor_installed and t.handles["floor"].visible, 30, "the floor")
        gui["mode"].value = "drag"
        _wait(lambda: not t.installed and not t.handles["tool"].visible, 30, "the tool to go")
        _wait(lambda: set(v.status()["contacts"]) == {"floor"}, 30, "a step's contact reports without the tool")
        assert v.status()["error"] == ""
    finally:
        v.close()


def test_scene_obstacles_are_drawn_and_follow_their_keyframes(tmp_path):
    pytest.importorskip("viser")
    from octoflex import scene as scene_mod
    from octoflex.viewer import Viewer
    from octoflex.viewer_tool import drawable_obstacles

    scene = tmp_path / "s.toml"
    scene.write_text("""
gravity = [0, 0, -9.81]
[body]
box = { lo = [0, 0, 0], hi = [0.1, 0.02, 0.02] }
max_level = 3
[material]
young = 3e4
poisson = 0.4
density = 1000
[[fixed]]
lo = [-1, -1, -1]
hi = [0.01, 1, 1]
[run]
mode = "dynamic"
dt = 0.01
steps = 10
[[obstacle]]
name = "table"
shape = "plane"
point = [0, 0, -0.01]
normal = [0, 0, 1]
[[obstacle]]
name = "tool"
shape = "capsule"
a = [0.08, -0.02, 0.04]
b = [0.08, 0.04, 0.04]
radius = 0.005
motion = [[0.0, 0.08, 0.01, 0.04], [1.0, 0.08, 0.01, 0.03]]
""")
    sc = scene_mod.load(str(scene))
    tables = drawable_obstacles(sc.data["obstacle"], sc.base_dir)
    v = Viewer(sc.build(), port=_free_port(), obstacles=tables).start()
    try:
        t = v.tools
        assert not t.floor, "a scene with a plane gets no second floor"
        assert t.tool_name == "viewer-tool", "the scene's own 'tool' keeps its name"
        assert len(t._keyframed) == 1
        handle, _ = t._keyframed[0]
        z0 = float(handle.position[2])
        _wait_sim(v, lambda s: s["time"] > 0.5, 5.0, "half a second of simulated time")
        _wait(lambda: float(handle.position[2]) < z0 - 0.003 or None, 30, "the keyframed capsule to be drawn lower")
        assert set(t.handles) >= {"tool", "arrow", "floor"} and not t.handles["floor"].visible
        assert v.status()["error"] == ""
    finally:
        v.close()


@pytest.mark.parametrize("target", ["demo", "scene"])
def test_view_command_with_a_tool_serves_the_client(tmp_path, target):
    """``octoflex view --tool``: the demo with a capsule; a scene with a mesh obstacle (read
    for drawing) and a sphere."""
    pytest.importorskip("viser")
    import signal
    import subprocess
    import sys
    import urllib.request

    import meshio

    from octoflex.shapes import icosphere

    if target == "scene":
        v, f = icosphere(2, radius=0.01, center=(0.05, 0.01, -0.02))
        meshio.write(tmp_path / "pebble.obj", meshio.Mesh(v, [("triangle", f)]))
        (tmp_path / "s.toml").write_text("""
[body]
box = { lo = [0, 0, 0], hi = [0.1, 0.02, 0.02] }
max_level = 3
[material]
young = 3e4
poisson = 0.4
density = 1000
[[fixed]]
lo = [-1, -1, -1]
hi = [0.01, 1, 1]
[run]
mode = "dynamic"
[[obstacle]]
name = "pebble"
shape = "mesh"
mesh = "pebble.obj"
""")
        args, shape = [str(tmp_path / "s.toml"), "--tool", "sphere"], "sphere"
    else:
        args, shape = ["--max-level", "3", "--tool", "capsule", "--tool-radius", "0.01"], "capsule"
    port = _free_port()
    proc = subprocess.Popen([sys.executable, "-m", "octoflex.cli", "view", *args, "--port", str(port)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
    try:
        lines = []
        t0 = time.time()
        while time.time() - t0 < 120:
            line = proc.stdout.readline()
            if not line:
                break
            lines.append(line)
            if line.startswith("octoflex viewer: http://"):
                break
        assert lines and lines[-1].startswith(f"octoflex viewer: http://127.0.0.1:{port}"), "".join(lines)
        assert f"mouse: tool {shape}" in lines[-1], lines[-1]
        html = urllib.request.urlopen(f"http://127.0.0.1:{port}", timeout=30).read().decode()
        assert "<html" in html.lower()
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
