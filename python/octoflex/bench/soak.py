"""Soak: a long run of the demo body (the built-in organ, fixed at one end, under gravity,
with its tip spring) with random pushes, checking that it stays finite and bounded and
that memory stays flat.

Every ``--push-every`` steps a new push replaces the previous one: a spring from a
random surface vertex to a target displaced by up to ``--push-distance`` in a random
direction, and a random force of up to ``--push-force`` on another random surface vertex.
Every step is checked: a finite displacement, max |u| below ``--bound``; energies are
sampled every 100 steps. Memory is the resident set (VmRSS) and its high-water mark
(VmHWM) from /proc/self/status, read after the first window (start) and at the end. The
run fails (exit 1) when a value is non-finite, a step is rejected, max |u| passes the
bound or the resident set grows by more than ``--max-growth-mib``.
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np

import octoflex as of


def add_arguments(parser) -> None:
    parser.add_argument("--steps", type=int, default=100_000, help="implicit Euler steps (default 100000)")
    parser.add_argument("--seed", type=int, default=0, help="random seed of the pushes (default 0)")
    parser.add_argument("--max-level", type=int, default=5, help="octree depth of the demo body (default 5, as the demo)")
    parser.add_argument("--dt", type=float, default=0.01, help="time step in s (default 0.01)")
    parser.add_argument("--push-every", type=int, default=250, help="steps between new random pushes (default 250)")
    parser.add_argument("--push-distance", type=float, default=0.02, help="largest push spring offset in m (default 0.02)")
    parser.add_argument("--push-force", type=float, default=0.5, help="largest push force in N (default 0.5)")
    parser.add_argument("--bound", type=float, default=0.2, help="largest admissible |u| in m (default 0.2, above the body's size: a blow-up, not a large push)")
    parser.add_argument("--max-growth-mib", type=float, default=16.0,
                        help="largest admissible growth of the resident set from the first window to the end (default 16)")


def memory_kib() -> dict[str, int]:
    """VmRSS and VmHWM of this process in KiB (0 where /proc is not available)."""
    out = {"rss_kib": 0, "hwm_kib": 0}
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    out["rss_kib"] = int(line.split()[1])
                elif line.startswith("VmHWM:"):
                    out["hwm_kib"] = int(line.split()[1])
    except OSError:
        import resource

        out["hwm_kib"] = int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
    return out


def run(steps: int, seed: int = 0, max_level: int = 5, dt: float = 0.01, push_every: int = 250,
        push_distance: float = 0.02, push_force: float = 0.5, bound: float = 0.2,
        windows: int = 10, progress: bool = False) -> dict:
    from ..cli import demo_simulation

    if steps < 1 or push_every < 1:
        raise of.InputError(f"steps and push_every must be >= 1, got steps={steps}, push_every={push_every}")
    rng = np.random.default_rng(seed)
    sim, _tip_spring, _ = demo_simulation(max_level)
    body = sim.body
    sv = body.surface_vertices
    lo, hi = sv.min(0), sv.max(0)
    # Push only where the body is free (outside the fixed end).
    free = np.flatnonzero(sv[:, 0] > lo[0] + 0.25 * (hi[0] - lo[0]))
    window = max(1, steps // windows)
    rows = []
    push_spring = None
    t0 = time.perf_counter()
    wstart = t0
    w = {"max_u": 0.0, "e_min": np.inf, "e_max": -np.inf, "iters": 0, "steps": 0, "unconverged": 0}
    totals = {"max_u": 0.0, "e_min": np.inf, "e_max": -np.inf, "unconverged": 0, "rejected": 0, "iterations": 0}
    mem_start = None
    failure = None
    for k in range(1, steps + 1):
        if (k - 1) % push_every == 0:
            if push_spring is not None:
                sim.remove_spring(push_spring)
            sim.clear_forces()
            a, b = rng.choice(free, size=2, replace=False)
            d = rng.normal(size=3)
            d *= rng.uniform(0.2, 1.0) * push_distance / np.linalg.norm(d)
            push_spring = sim.add_surface_spring(int(a), (sv[a] + d).tolist(), float(rng.uniform(10.0, 80.0)))
            f = rng.normal(size=3)
            f *= rng.uniform(0.0, 1.0) * push_force / np.linalg.norm(f)
            sim.add_surface_force(int(b), f.tolist())
        try:
            info = sim.step(dt)
        except of.DivergenceError as e:
            totals["rejected"] += 1
            failure = f"step {k} rejected: {e}"
            break
        u = sim.displacement
        mu = float(np.sqrt((u * u).sum(axis=1).max()))
        if not np.isfinite(mu):
            failure = f"step {k}: non-finite displacement"
            break
        w["max_u"] = max(w["max_u"], mu)
        w["iters"] += info["iterations"]
        w["steps"] += 1
        w["unconverged"] += 0 if info["converged"] else 1
        if k % 100 == 0 or k == steps:
            e = sim.energies()
            tot = e["kinetic"] + e["elastic"] + e["spring"] + e["gravity"]
            if not all(np.isfinite(list(e.values()))):
                failure = f"step {k}: non-finite energy {e}"
                break
            w["e_min"], w["e_max"] = min(w["e_min"], tot), max(w["e_max"], tot)
        if mu > bound:
            failure = f"step {k}: max |u| = {mu:.4g} m is over the bound {bound} m"
            break
        if k % window == 0 or k == steps:
            now = time.perf_counter()
            mem = memory_kib()
            if mem_start is None:
                mem_start = mem
            rows.append({"steps": k, "wall_seconds": now - t0, "steps_per_second": w["steps"] / (now - wstart),
                         "max_u": w["max_u"], "energy_min": w["e_min"], "energy_max": w["e_max"],
                         "mean_iterations": w["iters"] / max(1, w["steps"]), "unconverged": w["unconverged"], **mem})
            totals["max_u"] = max(totals["max_u"], w["max_u"])
            totals["e_min"], totals["e_max"] = min(totals["e_min"], w["e_min"]), max(totals["e_max"], w["e_max"])
            totals["unconverged"] += w["unconverged"]
            totals["iterations"] += w["iters"]
            w = {"max_u": 0.0, "e_min": np.inf, "e_max": -np.inf, "iters": 0, "steps": 0, "unconverged": 0}
            wstart = now
            if progress:
                r = rows[-1]
                print(f"soak: {k}/{steps} steps, {r['wall_seconds']:.1f} s, max |u| {r['max_u'] * 1000:.2f} mm, "
                      f"RSS {r['rss_kib'] / 1024:.1f} MiB", file=sys.stderr, flush=True)
    wall = time.perf_counter() - t0
    mem_end = memory_kib()
    mem_start = mem_start or mem_end
    return {
        "steps": rows[-1]["steps"] if rows else 0, "requested_steps": steps, "seed": seed, "max_level": max_level,
        "dt": dt, "dofs": sim.dofs, "wall_seconds": wall, "max_u": totals["max_u"],
        "energy_min": totals["e_min"], "energy_max": totals["e_max"], "unconverged_steps": totals["unconverged"],
        "rejected_steps": totals["rejected"], "mean_iterations": totals["iterations"] / max(1, rows[-1]["steps"] if rows else 1),
        "memory_start": mem_start, "memory_end": mem_end,
        "rss_growth_mib": (mem_end["rss_kib"] - mem_start["rss_kib"]) / 1024.0,
        "failure": failure, "rows": rows,
    }


def check(result: dict, bound: float, max_growth_mib: float) -> str | None:
    """Why the soak failed, or None."""
    if result["failure"]:
        return result["failure"]
    if result["steps"] != result["requested_steps"]:
        return f"only {result['steps']} of {result['requested_steps']} steps ran"
    if not result["max_u"] <= bound:
        return f"max |u| = {result['max_u']:.4g} m is over the bound {bound} m"
    if result["rss_growth_mib"] > max_growth_mib:
        return f"the resident set grew by {result['rss_growth_mib']:.1f} MiB (limit {max_growth_mib} MiB)"
    return None


def table(result: dict) -> str:
    lines = [f"soak: demo organ at max_level {result['max_level']} ({result['dofs']} DOFs), dt = {result['dt']} s, seed {result['seed']}",
             f"{'steps':>8} {'wall s':>8} {'steps/s':>8} {'max|u| mm':>10} {'E min J':>11} {'E max J':>11} {'CG it':>6} {'RSS MiB':>8} {'peak MiB':>8}"]
    for r in result["rows"]:
        lines.append(f"{r['steps']:8d} {r['wall_seconds']:8.1f} {r['steps_per_second']:8.0f} {r['max_u'] * 1000:10.3f} "
                     f"{r['energy_min']:11.4e} {r['energy_max']:11.4e} {r['mean_iterations']:6.1f} "
                     f"{r['rss_kib'] / 1024:8.1f} {r['hwm_kib'] / 1024:8.1f}")
    ms, me = result["memory_start"], result["memory_end"]
    lines.append(f"{result['steps']} steps in {result['wall_seconds']:.1f} s; max |u| {result['max_u'] * 1000:.3f} mm; "
                 f"total energy in [{result['energy_min']:.4e}, {result['energy_max']:.4e}] J; "
                 f"{result['unconverged_steps']} steps at the iteration cap, {result['rejected_steps']} rejected")
    lines.append(f"memory after the first window: RSS {ms['rss_kib'] / 1024:.1f} MiB, peak {ms['hwm_kib'] / 1024:.1f} MiB; "
                 f"at the end: RSS {me['rss_kib'] / 1024:.1f} MiB, peak {me['hwm_kib'] / 1024:.1f} MiB "
                 f"(growth {result['rss_growth_mib']:+.2f} MiB)")
    return "\n".join(lines)


def main(args) -> int:
    result = run(args.steps, seed=args.seed, max_level=args.max_level, dt=args.dt, push_every=args.push_every,
                 push_distance=args.push_distance, push_force=args.push_force, bound=args.bound,
                 progress=not args.quiet)
    why = check(result, args.bound, args.max_growth_mib)
    result["passed"] = why is None
    print(table(result))
    print("PASS: finite, bounded, memory flat" if why is None else f"FAIL: {why}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(result, fh, indent=1, default=float)
        print(f"wrote {args.json}")
    return 0 if why is None else 1
