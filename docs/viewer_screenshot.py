"""Makes docs/viewer-liver.png and measures the step rate while the liver is dragged.

    .venv/bin/python docs/viewer_screenshot.py [data/liver-smooth.obj] [--seconds 8]

The liver (centimetres, scaled to metres) at Nmax 5 in the viewer with its defaults
(multigrid, relative residual 1e-2, at most 10 CG iterations, dt = 10 ms), the
mechanical-leaves overlay on; headless Chromium (Playwright, Debian's package) drags a
point of the surface upwards and holds it while the statistics are sampled; the
screenshot is taken mid-drag. Prints the steps per second while dragging (JSON).
The browser renders in software (SwiftShader) on the same CPU cores as the simulation.
"""

from __future__ import annotations

import argparse
import io
import json
import shutil
import socket
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync",
        "--enable-unsafe-swiftshader", "--use-angle=swiftshader"]


def body_pixels(png: bytes, panel_x: int) -> np.ndarray:
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    mask = (r > g + 35) & (r > b + 45) & (r > 90)
    mask[:, panel_x:] = False
    return np.argwhere(mask)


def renice_tree(marker: str, nice: int) -> None:
    """Sets the niceness of every thread of the processes whose command line names our
    browser's (unique) profile directory, and of their children."""
    import os

    pids = set()
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                if marker.encode() in Path(f"/proc/{d}/cmdline").read_bytes():
                    pids.add(int(d))
            except OSError:
                pass
    for pid in pids:
        try:
            for tid in os.listdir(f"/proc/{pid}/task"):
                os.setpriority(os.PRIO_PROCESS, int(tid), nice)
        except OSError:
            pass


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("mesh", nargs="?", default=str(HERE.parent / "data" / "liver-smooth.obj"))
    ap.add_argument("--scale", type=float, default=0.01)
    ap.add_argument("--max-level", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=8.0, help="how long the drag is held")
    ap.add_argument("--out", default=str(HERE / "viewer-liver.png"))
    ap.add_argument("--fps", type=float, default=30.0, help="surface updates per second sent to the browser")
    ap.add_argument("--octree", default="mechanical leaves")
    ap.add_argument("--browser-nice", type=int, default=None,
                    help="renice the headless browser's processes (its GPU process raises itself to nice -8 and "
                         "renders in software on the CPU cores the simulation needs; a desktop browser renders on a GPU)")
    args = ap.parse_args()

    from playwright.sync_api import sync_playwright

    import octoflex as of
    from octoflex.io import read_surface
    from octoflex.viewer import Viewer, default_simulation

    v, f = read_surface(args.mesh)
    body = of.Body.from_mesh(np.asarray(v, float) * args.scale, f, max_level=args.max_level)
    sim = default_simulation(body)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    viewer = Viewer(sim, port=port, title="octoflex: liver", fps=args.fps).start()
    viewer.set_octree(args.octree, color_by="fill ratio")
    width, height = 1280, 800
    samples = []
    try:
        with sync_playwright() as p:
            user_dir = tempfile.mkdtemp(prefix="octoflex-shot-")
            ctx = p.chromium.launch_persistent_context(user_dir, executable_path=shutil.which("chromium"),
                                                       args=ARGS, headless=True, viewport={"width": width, "height": height})
            page = ctx.new_page()
            if args.browser_nice is not None:
                renice_tree(user_dir, args.browser_nice)
            page.goto(viewer.url)
            page.wait_for_selector("canvas", timeout=60_000)
            time.sleep(6)                                   # let it settle under gravity
            page.add_style_tag(content="#webgl-software-rendering { display: none !important; }")  # the "software WebGL" notice
            for attempt in range(4):                        # a press taken as an orbit is retried
                pix = body_pixels(page.screenshot(), int(0.64 * width))
                xs = pix[:, 1]
                x = int(np.percentile(xs, 5) + 0.7 * (np.percentile(xs, 99) - np.percentile(xs, 5)))
                y = int(np.median(pix[np.abs(xs - x) <= 2][:, 0]))
                page.mouse.move(x, y)
                time.sleep(0.2)
                page.mouse.down()
                for k in range(1, 26):
                    page.mouse.move(x + 3 * k, y - 11 * k)
                    time.sleep(0.05)
                t1 = time.time()
                while viewer.status()["grab"] is None and time.time() - t1 < 5:
                    time.sleep(0.1)
                if viewer.status()["grab"] is not None:
                    break
                print(f"drag attempt {attempt + 1} was not taken as a drag of the body; retrying", file=sys.stderr)
                page.mouse.up()
                viewer.reset_camera()
                time.sleep(2)
            t0 = time.time()
            shot = False
            while time.time() - t0 < args.seconds:
                time.sleep(0.5)
                s = viewer.status()
                if s["grab"] is not None:
                    samples.append(s["steps_per_second"])
                if not shot and time.time() - t0 > 0.5 * args.seconds:
                    page.screenshot(path=args.out)
                    shot = True
            page.mouse.up()
            ctx.close()
    finally:
        s = viewer.status()
        viewer.close()
    res = {"mesh": args.mesh, "max_level": args.max_level, "dofs": s["dofs"], "basis": s["basis"], "dt": s["dt"],
           "steps_per_second_while_dragging": {"mean": float(np.mean(samples)) if samples else None,
                                               "min": float(np.min(samples)) if samples else None, "samples": len(samples)},
           "step_seconds": s["step_seconds"], "browser_nice": args.browser_nice, "screenshot": args.out}
    print(json.dumps(res, indent=1))
    return 0 if samples else 1


if __name__ == "__main__":
    sys.exit(main())
