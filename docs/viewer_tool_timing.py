"""Step times of the viewer's tool mode (docs/viewer.md, "Tool mode"): the demo organ with
the viewer's defaults, stepped on this thread without a browser (``Viewer._step``, what the
simulation thread runs), free, with the tool above the body, and with the sphere pressing
the free end; with and without the floor.

    .venv/bin/python docs/viewer_tool_timing.py [--max-level 5] [--steps 40]
"""

import argparse
import os
import time

import numpy as np

from octoflex.viewer import Viewer, demo_viewer_simulation


def run(v, n):
    """Median step (ms) and mean CG iterations per step over n steps."""
    ts, cg = [], []
    for _ in range(n):
        t0 = time.perf_counter()
        v._step()
        ts.append(time.perf_counter() - t0)
        cg.append(v._stats.last.get("iterations", 0))
        if v._stats.error:
            raise SystemExit(v._stats.error)
    return 1000 * float(np.median(ts)), float(np.mean(cg))


def press(v, depth):
    """Targets the tool's lowest point ``depth`` below the body's current top under it."""
    t, s = v.tools, v._surface
    column = np.linalg.norm(np.cross(s - t.position, t.up), axis=1) < t.geometry.radius
    top = float((s[column] @ t.up).max())
    t.move(t.position + (top - t.position @ t.up + t.geometry.radius - depth) * t.up)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--max-level", type=int, default=5)
    ap.add_argument("--steps", type=int, default=40)
    a = ap.parse_args()
    n = a.steps
    print(f"load average {os.getloadavg()[0]:.1f}")
    v = Viewer(demo_viewer_simulation(max_level=a.max_level))
    run(v, n // 2)
    print("drag mode, no obstacles: %.1f ms, %.1f CG iterations per step" % run(v, n))
    for floor in (True, False):
        v = Viewer(demo_viewer_simulation(max_level=a.max_level), tool="sphere", floor=floor)
        t = v.tools
        run(v, 150)                         # the hanging body settles
        print(f"floor {floor}, tool above the body: %.1f ms, %.1f CG" % run(v, n))
        for label, depth in (("5 mm", 0.005), ("1 cm further", 0.01)):
            press(v, depth)                 # below the top as it is now (the body gives way)
            run(v, n)
            ms, cg = run(v, n)
            pts = {k: r["points"] for k, r in t.contacts.items()}
            print(f"floor {floor}, pressing {label}: {ms:.1f} ms, {cg:.1f} CG; force on the tool {t.status()['force_norm']:.3f} N; "
                  f"contact points {pts}")
    print(f"load average {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
