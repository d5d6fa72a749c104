"""Memory of a large corotational simulation: what each structure holds and the process's peak.

The SOFA liver ``data/liver.obj`` (centimetres, scaled to metres) at Nmax 7 (260 629 active
fine cells) by default, in the realtime scene of ``bench realtime``: the 15 % of its length
at the low-x end fixed, gravity, the tip load; corotational law (the default), multigrid,
every step to a relative residual of 1e-3, dt = 10 ms.

Reported:

* the bytes each structure holds after the steps (``Simulation.memory()``, the
  preconditioner split by ``Simulation.preconditioner_parts()``: per multigrid level its
  matrices, smoother and masks, the corotated levels' condensed cells, maps and scratch,
  the work vectors and the coarsest level's Cholesky factor), in MiB and bytes per fine
  cell;
* the resident set (``VmRSS``) at the start and end of each phase (the interpreter with
  numpy imported, the body's construction, the simulation's, the first step, which builds
  the preconditioner, and the steps after it) and each phase's own peak (``VmHWM``, reset
  at the phase's start through ``/proc/self/clear_refs``), so the phase where the process
  peaks shows, and the peak of the whole run (the largest phase peak);
* within the first step, the resident set sampled every 2 ms by a thread: when it peaks,
  against the step's preconditioner set-up time.

Linux only (``/proc/self``); the rates of a step are not this bench's business
(``bench realtime``).
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import numpy as np

import octoflex as of

MIB = 2.0**20


def add_arguments(p) -> None:
    p.add_argument("--level", type=int, default=7, help="liver Nmax (default 7)")
    p.add_argument("--steps", type=int, default=20, help="dynamic steps in all, the first included (default 20)")
    p.add_argument("--mesh", help="liver surface in centimetres (default: the checkout's data/liver.obj)")
    p.add_argument("--law", default="corotational", choices=["linear", "corotational", "neo-hookean"])


def status_kib(field: str) -> int:
    """A ``/proc/self/status`` field in KiB (``VmRSS``, ``VmHWM``)."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    raise RuntimeError(f"/proc/self/status has no {field}: this bench needs Linux")


def reset_peak() -> None:
    """Resets ``VmHWM`` to the current resident set (Linux 4.0+)."""
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")


class Phase:
    """Resident set at the start and end of a ``with`` block and its peak inside it."""

    def __init__(self, name: str, rows: list):
        self.name, self.rows = name, rows

    def __enter__(self):
        reset_peak()
        self.start = status_kib("VmRSS")
        self.t0 = time.perf_counter()
        return self

    def __exit__(self, *exc):
        peak, end = status_kib("VmHWM"), status_kib("VmRSS")
        self.rows.append({"phase": self.name, "rss_start_mib": self.start / 1024, "peak_mib": peak / 1024, "rss_end_mib": end / 1024,
                          "seconds": time.perf_counter() - self.t0})
        return False


class Sampler:
    """A thread reading ``VmRSS`` every ``period`` seconds: ``(t, KiB)`` pairs from its start."""

    def __init__(self, period: float = 0.002):
        self.period, self.samples, self._stop = period, [], threading.Event()

    def __enter__(self):
        self.t0 = time.perf_counter()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def _run(self):
        while not self._stop.is_set():
            self.samples.append((time.perf_counter() - self.t0, status_kib("VmRSS")))
            time.sleep(self.period)

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        return False


def mesh_path(arg: str | None) -> Path:
    from . import DATA

    path = Path(arg) if arg else DATA / "liver.obj"
    if not path.is_file():
        raise of.InputError(f"--mesh {path}: no such file (run from an octoflex checkout, whose data/ holds liver.obj, or name a surface)")
    return path


def structures(sim: of.Simulation) -> list[tuple[str, int]]:
    """(name, bytes) of every structure the simulation reports, the preconditioner by part."""
    m = sim.memory()
    rows = [(k, m[k]) for k in ("body", "discretization", "operators", "matrix_free")]
    rows += [(f"preconditioner: {k}", v) for k, v in sim.preconditioner_parts().items() if v]
    rows += [(k, m[k]) for k in ("linearization", "state")]
    return rows


def run(args) -> dict:
    from octoflex.io import read_surface

    from .realtime import liver_load_shares

    quiet = getattr(args, "quiet", False)
    phases: list[dict] = []
    with Phase("interpreter, numpy, octoflex", phases):
        pass
    with Phase("body (octree, fill, hierarchy)", phases):
        v, t = read_surface(mesh_path(args.mesh))
        v = np.asarray(v, float) * 0.01
        body = of.Body.from_mesh(v, t, max_level=args.level)
    cells = int(body.fill(args.level).size)
    with Phase("simulation (matrix-free operator, masses)", phases):
        mat = of.Material(young=1e4, poisson=0.45, density=1000.0, rayleigh_stiffness=0.01, rayleigh_mass=0.1)
        sim = of.Simulation(body, mat, basis="multigrid", tolerance=1e-3, max_iterations=200, law=args.law)
        lo, hi = v.min(0), v.max(0)
        sim.fix_box(lo - 1.0, [lo[0] + 0.15 * (hi[0] - lo[0]), hi[1] + 1.0, hi[2] + 1.0])
        sim.gravity = [0.0, 0.0, -9.81]
        for vertex, share in liver_load_shares(v, t):
            sim.add_surface_force(vertex, [0.0, 0.0, -0.5 * share])
    with Phase("first step (preconditioner set-up)", phases), Sampler() as sampler:
        first = sim.step(0.01)
    its = [first["iterations"]]
    with Phase(f"steps 2-{args.steps}", phases):
        for _ in range(args.steps - 1):
            its.append(sim.step(0.01)["iterations"])
    t_peak, kib_peak = max(sampler.samples, key=lambda s: s[1]) if sampler.samples else (0.0, 0)
    parts = structures(sim)
    total = sum(b for _, b in parts)
    result = {
        "mesh": _shown(mesh_path(args.mesh)), "level": args.level, "fine_cells": cells, "dofs": sim.dofs, "law": args.law, "steps": args.steps,
        "cg_iterations": its, "structures": dict(parts), "structures_total": total, "phases": phases,
        "peak_mib": max(p["peak_mib"] for p in phases),
        "first_step": {"seconds": first["wall_time"], "preconditioner_setup_s": first["preconditioner_setup"],
                       "sampled_peak_mib": kib_peak / 1024, "sampled_peak_at_s": t_peak},
    }
    result["peak_bytes_per_fine_cell"] = result["peak_mib"] * MIB / cells
    if not quiet:
        print(f"  {args.steps} steps: CG iterations {its}")
    return result


def print_tables(r: dict) -> None:
    cells = r["fine_cells"]
    print(f"Liver {Path(r['mesh']).name} Nmax {r['level']}: {cells} active fine cells, {r['dofs']} DOFs, {r['law']}, "
          f"{r['steps']} dynamic steps (dt 10 ms, multigrid, relative residual 1e-3; CG iterations {min(r['cg_iterations'])}-{max(r['cg_iterations'])})")
    print()
    print("| structure (after the steps) | MiB | B per fine cell |")
    print("|---|---|---|")
    for name, b in r["structures"].items():
        print(f"| {name} | {b / MIB:.2f} | {b / cells:.0f} |")
    t = r["structures_total"]
    print(f"| **total held** | **{t / MIB:.2f}** | **{t / cells:.0f}** |")
    print()
    print("| phase | RSS at start MiB | peak in the phase MiB | RSS at end MiB | seconds |")
    print("|---|---|---|---|---|")
    running = 0.0
    for p in r["phases"]:
        running = max(running, p["peak_mib"])
        print(f"| {p['phase']} | {p['rss_start_mib']:.1f} | {p['peak_mib']:.1f} | {p['rss_end_mib']:.1f} | {p['seconds']:.2f} |")
    worst = max(r["phases"], key=lambda p: p["peak_mib"])
    print()
    f = r["first_step"]
    print(f"peak of the run: {r['peak_mib']:.1f} MiB = {r['peak_bytes_per_fine_cell']:.0f} B per fine cell, all included "
          f"(in the phase '{worst['phase']}', {worst['peak_mib'] - max(worst['rss_start_mib'], worst['rss_end_mib']):.1f} MiB above its start and end)")
    print(f"first step: {f['seconds']:.2f} s, of which the preconditioner set-up {f['preconditioner_setup_s']:.2f} s; "
          f"sampled resident peak {f['sampled_peak_mib']:.1f} MiB at {f['sampled_peak_at_s']:.2f} s into the step")


def main(args) -> int:
    r = run(args)
    print_tables(r)
    if args.json:
        Path(args.json).write_text(json.dumps(r, indent=1))
        print(f"wrote {args.json}")
    return 0


def _shown(path) -> str:
    """The mesh path as the JSON records it: relative to the working directory where it is
    inside it (the tables in docs/bench/ stay free of machine paths), else as given."""
    import os

    p = os.path.abspath(str(path))
    rel = os.path.relpath(p)
    return p if rel.startswith("..") else rel
