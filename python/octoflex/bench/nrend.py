"""N_Rend: the surface evaluated for a camera against the full-level surface.

The body (the liver ``data/liver-smooth.obj`` scaled from centimetres to metres, or the
built-in demo organ) is fixed over the first 15 % of its x extent, loaded by gravity and a
0.5 N downward force on its far tip, and solved statically (E = 200 kPa: the liver's tip
sags by about 8 mm, 12 % of its length). A camera looks at one side of it (from -y and above, aimed at the free half,
so part of the body is off-screen and the far side faces away; 1920 x 1080), and a far
camera sees all of it from about 3 body sizes (1280 x 720: small on screen). For each Nmax the table
gives: the vertices the camera classifies visible, the largest on-screen distance between
the camera surface and the full-level surface over the *truly* visible vertices (in the
image, in front, on a camera-facing triangle of the full surface), the vertices evaluated
at Nmax, the mean level of hidden vertices, the evaluation work saved (hierarchical
coefficient reads; distinct vertex values), and the time of one camera surface (median of
repeats: pyramid + details + visibility + evaluation; the pyramid-and-details and the
visibility parts beside) against ``deformed_surface()``.

Target: max visible error ≤ 1 px (the level choice proves ≤ ``--tolerance-px``).
"""

from __future__ import annotations

import json
import time

import numpy as np

import octoflex as of
from octoflex.rendering import Camera, project, visible_vertices


def add_arguments(parser) -> None:
    parser.add_argument("--levels", type=int, nargs="+", default=[5, 6], help="liver Nmax values (default 5 6)")
    parser.add_argument("--tolerance-px", type=float, default=0.5, help="pixel tolerance of the level choice (default 0.5)")
    parser.add_argument("--height-px", type=float, default=1080.0, help="image height in pixels (default 1080)")
    parser.add_argument("--repeats", type=int, default=20, help="timing repeats (default 20)")
    parser.add_argument("--demo-body", action="store_true", help="use the built-in organ instead of the liver")


def loaded_simulation(vertices: np.ndarray, triangles: np.ndarray, level: int, young: float = 2e5) -> of.Simulation:
    """Fixed over the first 15 % of x, gravity and 0.5 N down on the far tip, static
    (E = 200 kPa: the liver's tip sags by about 8 mm, 12 % of its length)."""
    body = of.Body.from_mesh(vertices, triangles, max_level=level)
    sim = of.Simulation(body, of.Material(young=young, poisson=0.45, density=1000.0), basis="multigrid", tolerance=1e-8,
                        gravity=[0.0, 0.0, -9.81], law="linear")
    lo, hi = vertices.min(0), vertices.max(0)
    sim.fix_box(lo - 1.0, [lo[0] + 0.15 * (hi[0] - lo[0]), hi[1] + 1.0, hi[2] + 1.0])
    sim.add_surface_force(int(np.argmax(vertices[:, 0])), [0.0, 0.0, -0.5])
    sim.solve_static()
    return sim


def side_camera(vertices: np.ndarray, height_px: float = 1080.0) -> Camera:
    """Looks at the free half of the body from -y and a little above."""
    lo, hi = vertices.min(0), vertices.max(0)
    c, size = 0.5 * (lo + hi), float((hi - lo).max())
    target = c + np.array([0.2 * size, 0.0, -0.05 * size])
    return Camera(position=(target + size * np.array([0.0, -0.9, 0.35])).tolist(), look_at=target.tolist(),
                  fov_y_degrees=40.0, height_px=height_px, width_px=height_px * 16 / 9)


def far_camera(vertices: np.ndarray, height_px: float = 720.0) -> Camera:
    """The whole body in view from about 3 body sizes (small on screen: coarse levels)."""
    lo, hi = vertices.min(0), vertices.max(0)
    c, size = 0.5 * (lo + hi), float((hi - lo).max())
    return Camera(position=(c + size * np.array([0.3, -2.8, 1.0])).tolist(), look_at=c.tolist(),
                  fov_y_degrees=40.0, height_px=height_px, width_px=height_px * 16 / 9)


def check(sim: of.Simulation, camera: Camera, tolerance_px: float = 0.5, repeats: int = 5) -> dict:
    """The camera surface against the full surface: errors, levels, work and times."""
    body = sim.body
    tri = np.asarray(body.surface_triangles, np.int64)
    full = sim.deformed_surface()
    verts, levels, info = sim.surface_for_camera(camera, tolerance_px=tolerance_px)
    truly = visible_vertices(camera, full, tri)
    pa, _ = project(camera, verts)
    pb, _ = project(camera, full)
    err = np.linalg.norm(pa - pb, axis=1)
    nmax = body.max_level
    hidden = ~info["visible"]
    t_cam, t_full, phases = [], [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        inf = sim.surface_for_camera(camera, tolerance_px=tolerance_px)[2]
        t1 = time.perf_counter()
        phases.append([inf["pyramid_seconds"], inf["visibility_seconds"], inf["evaluation_seconds"]])
        sim.deformed_surface()
        t2 = time.perf_counter()
        t_cam.append(t1 - t0)
        t_full.append(t2 - t1)
    return {
        "max_level": nmax, "vertices": len(verts), "dofs": sim.dofs,
        "max_displacement": float(np.linalg.norm(full - np.asarray(body.surface_vertices), axis=1).max()),
        "truly_visible": int(truly.sum()), "classified_visible": int(info["visible_count"]),
        "missed_visible": int((truly & hidden).sum()),
        "max_visible_error_px": float(err[truly].max()) if truly.any() else 0.0,
        "max_error_px_all": float(np.nanmax(err)),
        "hidden_coarser": bool(np.all(levels[hidden] < nmax)),
        "at_full_level": int(info["at_full_level"]), "per_level": list(info["per_level"]),
        "mean_level_visible": float(levels[info["visible"]].mean()) if info["visible"].any() else float("nan"),
        "work_saved": float(info["work_saved"]),
        "work_saved_with_visibility": float(info["work_saved_with_visibility"]),
        "exact_facing_evaluations": int(info["exact_facing_evaluations"]),
        "values_read": int(info["values_read"]), "values_read_full": int(info["values_read_full"]),
        "values_saved": 1.0 - info["values_read"] / max(1, info["values_read_full"]),
        "camera_seconds": float(np.median(t_cam)), "full_seconds": float(np.median(t_full)),
        "pyramid_seconds": float(np.median([p[0] for p in phases])), "visibility_seconds": float(np.median([p[1] for p in phases])),
        "evaluation_seconds": float(np.median([p[2] for p in phases])), "tolerance_px": tolerance_px,
    }


def line(name: str, r: dict) -> str:
    return (f"N_Rend {name} Nmax {r['max_level']}: max visible error {r['max_visible_error_px']:.3f} px "
            f"(target <= 1 px) over {r['truly_visible']} visible of {r['vertices']} vertices; "
            f"{r['at_full_level']} at Nmax; work saved {100 * r['work_saved']:.0f} % (coefficient reads), "
            f"{100 * r['work_saved_with_visibility']:.0f} % counting the visibility pass, "
            f"{100 * r['values_saved']:.0f} % (vertex values); camera surface {1e3 * r['camera_seconds']:.2f} ms "
            f"vs full {1e3 * r['full_seconds']:.2f} ms")


def main(args) -> int:
    from .realtime import liver_surface

    if args.demo_body:
        from octoflex.shapes import organ

        surf, name = organ(), "organ"
    else:
        surf, name = liver_surface(), "liver"
    v, t = surf
    rows = []
    hdr = f"{'body, camera':<12}{'Nmax':>5}{'verts':>7}{'visible':>8}{'miss':>5}{'err px':>8}{'at Nmax':>8}{'saved reads':>12}{'saved vals':>11}{'camera ms':>10}{'full ms':>9}{'pyr ms':>8}{'vis ms':>8}"
    out = []
    cams = [("close", side_camera(v, args.height_px)), ("far", far_camera(v, args.height_px * 2 / 3))]
    for level in args.levels:
        sim = loaded_simulation(v, t, level)
        sim.surface_for_camera(cams[0][1])          # the per-body precomputation, once
        for cname, cam in cams:
            r = check(sim, cam, args.tolerance_px, args.repeats)
            r["body"], r["camera"] = name, cname
            rows.append(r)
            out.append(f"{name + ' ' + cname:<12}{level:>5}{r['vertices']:>7}{r['truly_visible']:>8}{r['missed_visible']:>5}{r['max_visible_error_px']:>8.3f}"
                       f"{r['at_full_level']:>8}{100 * r['work_saved']:>11.0f}%{100 * r['values_saved']:>10.0f}%"
                       f"{1e3 * r['camera_seconds']:>10.2f}{1e3 * r['full_seconds']:>9.2f}{1e3 * r['pyramid_seconds']:>8.2f}{1e3 * r['visibility_seconds']:>8.2f}")
    print(hdr)
    print("\n".join(out))
    for r in rows:
        print(line(f"{r['body']} {r['camera']} camera", r))
    ok = all(r["max_visible_error_px"] <= 1.0 for r in rows)
    print("PASS: every visible vertex within 1 px of the full surface" if ok else "FAIL: a visible vertex is more than 1 px off")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1, default=float)
        print(f"wrote {args.json}")
    return 0 if ok else 1
