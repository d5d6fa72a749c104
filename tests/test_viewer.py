"""The browser viewer, end to end: headless Chromium (Debian's package) driven by
Playwright opens the viser client, the mesh is drawn, a mouse drag on the surface goes
through the viewer's own event path (the client's ray cast and drag messages), and the
simulation state shows the grabbed point following the drag and coming back after
release. Also: ``octoflex simulate --render`` writes an animation with no display."""

import contextlib
import io
import shutil
import socket
import subprocess
import sys
import tempfile
import time

import numpy as np
import pytest

from conftest import ROOT

CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--enable-unsafe-swiftshader", "--use-angle=swiftshader"]


def _chromium() -> str:
    for name in ("chromium", "chromium-browser"):
        path = shutil.which(name)
        if path:
            return path
    pytest.skip("Chromium is not installed (make py-test installs Debian's chromium package when it can: "
                "`apt-get install chromium` as root); the browser test needs it")


@contextlib.contextmanager
def _browser_page(viewer, exe: str, width: int, height: int):
    """A headless Chromium page (width x height px) on `viewer`, once it has connected; skips
    the test when the browser does not start (a broken install is not a viewer failure)."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        try:
            ctx = p.chromium.launch_persistent_context(tempfile.mkdtemp(prefix="octoflex-chromium-"), executable_path=exe,
                                                       args=CHROMIUM_ARGS, headless=True, viewport={"width": width, "height": height})
        except Exception as e:
            pytest.skip(f"Chromium at {exe} does not start under Playwright: {e}")
        try:
            page = ctx.new_page()
            page.goto(viewer.url)
            page.wait_for_selector("canvas", timeout=60_000)
            _wait(lambda: viewer.status()["camera"] if viewer.status()["clients"] >= 1 else None, 60, "the browser to connect")
            yield page
        finally:
            ctx.close()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait(cond, timeout, what):
    t0 = time.time()
    while time.time() - t0 < timeout:
        v = cond()
        if v is not None and v is not False:
            return v
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def _wait_sim(viewer, cond, sim_seconds, what, since=None, wall_limit=300):
    """Waits for ``cond(status)`` to hold within ``sim_seconds`` of simulated time from
    ``since`` (default: now), the physics criterion, the same on a loaded machine where
    the viewer steps slower than real time; ``wall_limit`` only bounds a viewer that
    stopped stepping."""
    t_start = viewer.status()["time"] if since is None else since
    t0 = time.time()
    while True:
        s = viewer.status()
        v = cond(s)
        if v is not None and v is not False:
            return v
        if s["time"] - t_start > sim_seconds:
            raise AssertionError(f"{what}: not within {sim_seconds} s of simulated time; last status {s}")
        if time.time() - t0 > wall_limit:
            raise AssertionError(f"{what}: the viewer stepped {s['time'] - t_start:.2f} s of simulated time in "
                                 f"{wall_limit} s of wall time; last status {s}")
        time.sleep(0.05)


def _paused_passes(viewer, n, what):
    """Waits until the simulation loop has gone round ``n`` more times paused."""
    p0 = viewer.paused_passes
    _wait(lambda: viewer.paused_passes >= p0 + n, 60, what)


def _body_pixels(png: bytes, width: int) -> np.ndarray:
    """(y, x) of the pixels with the body's reddish colour, left of the GUI panel."""
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    mask = (r > g + 35) & (r > b + 45) & (r > 90)
    mask[:, int(0.62 * width):] = False
    return np.argwhere(mask)


def _drag_start(page, viewer, width, attempts=3):
    """Presses on the free end of the body and drags 96 px up; returns the viewer's grab.
    A press the browser did not take as a drag of the body (it orbited instead, e.g. on a
    loaded machine) is retried from the home view."""
    for attempt in range(attempts):
        pix = _body_pixels(page.screenshot(), width)
        # The free end: the body is fixed at its -x end, which is on the left.
        xs = pix[:, 1]
        x = int(np.percentile(xs, 10) + 0.75 * (np.percentile(xs, 98) - np.percentile(xs, 10)))
        y = int(np.median(pix[np.abs(xs - x) <= 2][:, 0]))
        page.mouse.move(x, y)
        time.sleep(0.2)
        page.mouse.down()
        for k in range(1, 13):
            page.mouse.move(x, y - 8 * k)
            time.sleep(0.05)
        try:
            return _wait(lambda: viewer.status()["grab"], 30, "the drag to grab a surface vertex")
        except AssertionError:
            page.mouse.up()
            if attempt == attempts - 1:
                raise
            viewer.reset_camera()
            time.sleep(2.0)


@pytest.mark.timeout(900, method="thread")  # browser start, drawing and drag waits add up on a loaded machine
def test_browser_drag_moves_the_grabbed_point_and_release_lets_go():
    exe = _chromium()
    pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    pytest.importorskip("viser")
    from octoflex.viewer import Viewer, demo_viewer_simulation

    viewer = Viewer(demo_viewer_simulation(max_level=3, gravity=False), port=_free_port()).start()
    width, height = 1000, 700
    try:
        with _browser_page(viewer, exe, width, height) as page:
            # The mesh is drawn: enough body-coloured pixels in the 3-D view.
            _wait(lambda: (lambda q: q if len(q) > 2000 else None)(_body_pixels(page.screenshot(), width)),
                  60, "the surface to be drawn (a non-blank screenshot)")
            assert viewer.status()["grab"] is None
            _drag_start(page, viewer, width)

            def following(s):
                # Hold: the body follows the spring, 30 % of the pull within 2 s of
                # simulated time (however slowly the machine steps).
                grab = s["grab"]
                assert grab is not None, "the grab ended while the button was held"
                start, target, pos = (np.array(grab[k]) for k in ("start", "target", "position"))
                pull = target - start
                along = (pos - start) @ pull / max(np.linalg.norm(pull), 1e-300)
                return pull if np.linalg.norm(pull) > 0.005 and along > 0.3 * np.linalg.norm(pull) else None

            pull = _wait_sim(viewer, following, 2.0, "the grabbed point to follow 30 % of the drag")
            assert pull[2] > 0.5 * np.linalg.norm(pull), f"dragging up the screen should pull up (+z): {pull}"
            page.mouse.up()
            released = _wait(lambda: viewer.status()["last_grab"] if viewer.status()["grab"] is None else None, 120, "the release")

            def returned(s):
                last = s["last_grab"]
                back = np.linalg.norm(np.array(last["position"]) - np.array(last["start"]))
                return back < 0.2 * last["peak_displacement"]

            _wait_sim(viewer, returned, 2.0, "the released point to return within 20 % of its peak displacement",
                      since=released["released_at"])
        s = viewer.status()
        assert s["error"] == "", s["error"]
        assert s["steps_per_second"] > 0
    finally:
        viewer.close()


@pytest.mark.timeout(900, method="thread")
def test_browser_drag_refines_adaptive_leaves_and_release_merges_them():
    """``octoflex view --adaptive``: the mechanical leaves (drawn in the browser) refine
    where the mouse pulls and merge after release; the DOF count follows in the status."""
    exe = _chromium()
    pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    pytest.importorskip("viser")
    import octoflex as of
    from octoflex.viewer import Viewer, demo_viewer_simulation

    sim = demo_viewer_simulation(max_level=4, gravity=False)
    sim.adaptive = of.AdaptiveParams(interval=2, min_change_fraction=0.0)
    viewer = Viewer(sim, port=_free_port()).start()
    viewer.set_octree("mechanical leaves")
    width, height = 1000, 700
    try:
        with _browser_page(viewer, exe, width, height) as page:
            _wait(lambda: (lambda q: q if len(q) > 2000 else None)(_body_pixels(page.screenshot(), width)),
                  60, "the surface to be drawn (a non-blank screenshot)")
            before = viewer.status()
            assert before["adaptive"] and before["leaves"] > 0 and "DOFs" in viewer._stats_markdown()
            _drag_start(page, viewer, width)
            refined = _wait_sim(viewer, lambda s: s if s["leaves"] > before["leaves"] and s["dofs"] > before["dofs"] else None,
                                1.0, "the leaves to refine around the grab")
            page.mouse.up()
            released = _wait(lambda: viewer.status()["last_grab"] if viewer.status()["grab"] is None else None, 120, "the release")
            _wait_sim(viewer, lambda s: s["leaves"] < refined["leaves"] and s["dofs"] < refined["dofs"], 10.0,
                      "the leaves to merge after release", since=released["released_at"])
        assert viewer.status()["error"] == "", viewer.status()["error"]
    finally:
        viewer.close()


def test_viewer_controls_take_effect_without_restart():
    pytest.importorskip("viser")
    from octoflex.viewer import Viewer, demo_viewer_simulation

    viewer = Viewer(demo_viewer_simulation(max_level=3), port=_free_port()).start()
    try:
        _wait(lambda: True if viewer.status()["steps"] > 5 else None, 60, "steps")
        viewer.submit(lambda: setattr(viewer.sim, "basis", "jacobi"))
        _wait(lambda: True if viewer.status()["basis"] == "jacobi" else None, 60, "the basis change")
        p0 = viewer.paused_passes
        viewer.paused = True
        # Once the loop has seen the pause, a step in flight has finished and been counted.
        _wait(lambda: viewer.paused_passes > p0, 60, "the simulation loop to see the pause")
        n = viewer.status()["steps"]
        _paused_passes(viewer, 30, "30 passes of the paused loop")
        assert viewer.status()["steps"] == n, "paused but still stepping"
        viewer._single_steps += 1
        _wait(lambda: True if viewer.status()["steps"] >= n + 1 else None, 60, "one step")
        _paused_passes(viewer, 30, "30 passes of the paused loop after the single step")
        assert viewer.status()["steps"] == n + 1, "a single step while paused ran more than one step"
        viewer.set_octree("all levels", color_by="fill ratio")
        _wait(lambda: viewer.octree, 60, "the octree overlay")
        assert viewer.status()["error"] == ""
    finally:
        viewer.close()


def test_simulate_render_writes_a_gif(tmp_path):
    pytest.importorskip("imageio", reason="imageio is not installed (make build installs it)")
    gif = tmp_path / "beam.gif"
    r = subprocess.run([sys.executable, "-m", "octoflex.cli", "simulate", str(ROOT / "examples" / "beam_dynamic.toml"),
                        "--render", str(gif)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    data = gif.read_bytes()
    assert data[:6] in (b"GIF89a", b"GIF87a") and len(data) > 5000
    import imageio.v3 as iio

    frames = iio.imread(gif, index=None)
    assert frames.shape[0] >= 5 and frames.std() > 5
    assert not np.array_equal(frames[0], frames[-1]), "the animation does not move"


@pytest.mark.parametrize("target", ["demo", "mesh", "scene"])
def test_view_command_serves_the_client(tmp_path, target):
    pytest.importorskip("viser")
    import signal
    import urllib.request

    if target == "mesh":
        import meshio

        from octoflex.shapes import icosphere

        v, f = icosphere(3, radius=0.05)
        path = tmp_path / "ball.obj"
        meshio.write(path, meshio.Mesh(v, [("triangle", f)]))
        extra = [str(path), "--max-level", "3"]
    elif target == "scene":
        extra = [str(ROOT / "examples" / "beam_dynamic.toml"), "--max-level", "2"]
    else:
        extra = ["--max-level", "3"]
    port = _free_port()
    proc = subprocess.Popen([sys.executable, "-m", "octoflex.cli", "view", *extra, "--port", str(port)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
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
        html = urllib.request.urlopen(f"http://127.0.0.1:{port}", timeout=30).read().decode()
        assert "<html" in html.lower()
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
