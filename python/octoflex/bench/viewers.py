"""Many viewers: one ``octoflex view`` server with 1 and with N browser clients at once.

The viewer (the demo organ, N_Rend on, real-time pacing off unless ``--pacing on``) runs
in this process; the clients are websocket connections speaking viser's protocol
(:mod:`octoflex.bench.viewer_clients`, each reports a camera as a browser does and reads
every frame), all in one separate process, so that killing that process with SIGKILL is
an abrupt disconnect of every client (no close handshake).

Rates (default): rounds of a 1-client window and an N-client window of ``--seconds``
each, alternated so that a change of the machine's load hits both, the first client
dragging the body in both (held 2 s, released 2 s: every frame differs, and viser sends
only what changed, so a body at rest would cost nothing to serve); the steps per second
of each window, the CPU the serving threads (viser's, the viewer's publish thread) used,
and the ratio of the N-client rate to the 1-client rate (median over the rounds; target
``--target-ratio``, 0.8). Then N clients again, the first dragging the body, killed
mid-drag: the time until the server lists no client and the grab is released.

Soak (``--soak``): N clients for ``--seconds`` in all, the first dragging the body (held
2 s, released 2 s), the client process killed and restarted every ``--churn-seconds``;
in every second cycle the clients first stop reading for the second half of it (SIGSTOP:
connections open but silent, as when a network drops, a drag possibly held). Every kill
must leave nothing behind (no client, no grab within 10 s).

Both sample the resident set (VmRSS) every ``--sample-seconds`` and fail (exit 1) when it
grows by more than ``--max-growth-mib`` from the first samples after the warm-up (the
first tenth of the run) to the last ones, or when the viewer reports an error.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import threading
import time

import numpy as np

from .soak import memory_kib


def add_arguments(parser) -> None:
    parser.add_argument("--clients", type=int, default=20, help="clients connected at once (default 20)")
    parser.add_argument("--seconds", type=float, default=20.0, help="length of each window (rates) or of the whole soak (default 20)")
    parser.add_argument("--rounds", type=int, default=2, help="rates: alternated 1-client / N-client rounds (default 2)")
    parser.add_argument("--max-level", type=int, default=5, help="octree depth of the demo organ (default 5, as `octoflex view`)")
    parser.add_argument("--soak", action="store_true", help="the soak: N clients with a scripted drag, killed and restarted every --churn-seconds")
    parser.add_argument("--churn-seconds", type=float, default=60.0, help="soak: seconds between abrupt disconnects of every client (default 60)")
    parser.add_argument("--sample-seconds", type=float, default=2.0, help="seconds between two resident-set samples (default 2)")
    parser.add_argument("--pacing", choices=["on", "off"], help="real-time pacing of the viewer (default: off for rates, on for the soak)")
    parser.add_argument("--max-growth-mib", type=float, default=16.0, help="largest admissible resident-set growth after the warm-up (default 16)")
    parser.add_argument("--target-ratio", type=float, default=0.8, help="rates: N-client rate / 1-client rate at least this (default 0.8)")


def thread_cpu_seconds() -> dict[str, float]:
    """CPU seconds (user + system) of each Python thread of this process, by name
    (Linux /proc; empty elsewhere). Native threads (rayon's workers) are not listed."""
    tck = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    out: dict[str, float] = {}
    for t in threading.enumerate():
        try:
            with open(f"/proc/self/task/{t.native_id}/stat") as fh:
                f = fh.read().rsplit(")", 1)[1].split()
        except (OSError, TypeError):
            continue
        out[t.name] = out.get(t.name, 0.0) + (int(f[11]) + int(f[12])) / tck
    return out


def serving_cpu(before: dict[str, float], after: dict[str, float]) -> float:
    """CPU seconds the serving threads used between two :func:`thread_cpu_seconds`: every
    Python thread but the simulation loop, the main thread and this bench's own."""
    skip = ("octoflex-_sim_loop", "MainThread")
    return sum(c - before.get(n, 0.0) for n, c in after.items() if not n.startswith(skip) and not n.startswith("viewers-bench"))


class Clients:
    """The client process (:mod:`octoflex.bench.viewer_clients`); its JSON lines are read
    by a thread into :attr:`stats`."""

    def __init__(self, viewer, count: int, drag: bool = False):
        url = viewer.url.replace("http://", "ws://")
        cmd = [sys.executable, "-m", "octoflex.bench.viewer_clients", url, "--clients", str(count),
               "--look-at", *map(str, viewer.center), "--distance", str(1.5 * viewer.size)]
        if drag:
            rest = viewer._rest
            tip = rest[int(np.argmax(rest[:, 0]))]        # the demo's free end (fixed at -x)
            cmd += ["--drag", *map(str, tip), "--drag-amplitude", str(0.15 * viewer.size), "--drag-delay", "0.5"]
        self.count = count
        self.stats: dict = {}
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        self._reader = threading.Thread(target=self._read, daemon=True, name="viewers-bench-clients")
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            try:
                self.stats = json.loads(line)
            except ValueError:
                pass

    def wait_connected(self, viewer, timeout: float = 120.0) -> None:
        t0 = time.perf_counter()
        while viewer.status()["clients"] < self.count:
            if self.proc.poll() is not None or time.perf_counter() - t0 > timeout:
                raise RuntimeError(f"only {viewer.status()['clients']} of {self.count} clients connected "
                                   f"({self.stats.get('last_error') or 'no error reported'})")
            time.sleep(0.05)

    def kill(self) -> None:
        """SIGKILL: every connection drops without a close handshake."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
        self.proc.wait()
        self._reader.join(timeout=5)


def wait_clean(viewer, timeout: float = 10.0) -> float | None:
    """Seconds until the server lists no client and no grab is held (None: not within ``timeout``)."""
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < timeout:
        s = viewer.status()
        if s["clients"] == 0 and s["grab"] is None:
            return time.perf_counter() - t0
        time.sleep(0.02)
    return None


def heap_in_use_mib() -> float | None:
    """Memory the C allocator has handed out and not had back, over all its arenas, MiB
    (glibc's ``mallinfo2().uordblks``; blocks it mmapped on their own are not counted);
    None where the C library has no ``mallinfo2``. Next to the resident set it tells a
    leak (both grow) from freed memory the allocator keeps (only the resident set grows)."""
    import ctypes
    import platform

    if not sys.platform.startswith("linux") or platform.libc_ver()[0] != "glibc":
        return None

    class _Mallinfo2(ctypes.Structure):
        _fields_ = [(n, ctypes.c_size_t) for n in ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks",
                                                   "fsmblks", "uordblks", "fordblks", "keepcost")]

    try:
        fn = ctypes.CDLL("libc.so.6").mallinfo2
    except (OSError, AttributeError):
        return None
    fn.restype = _Mallinfo2
    return fn().uordblks / 2**20


class Sampler:
    """Samples (t, phase, clients, steps, RSS MiB) every ``period`` seconds in a thread."""

    def __init__(self, viewer, period: float):
        self.viewer, self.period, self.phase = viewer, period, "start"
        self.rows: list[dict] = []
        self._stop = threading.Event()
        self.t0 = time.perf_counter()
        self._thread = threading.Thread(target=self._run, daemon=True, name="viewers-bench-sampler")
        self._thread.start()

    def sample(self) -> dict:
        s, m = self.viewer.status(), memory_kib()
        row = {"t": time.perf_counter() - self.t0, "phase": self.phase, "clients": s["clients"], "steps": s["steps"],
               "rss_mib": m["rss_kib"] / 1024, "hwm_mib": m["hwm_kib"] / 1024, "heap_mib": heap_in_use_mib()}
        self.rows.append(row)
        return row

    def _run(self) -> None:
        while not self._stop.wait(self.period):
            self.sample()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.sample()


def memory_growth(rows: list[dict]) -> dict:
    """Resident set after the warm-up (median of the samples in the second tenth of the
    run) against the end (median of the last tenth), MiB."""
    n = len(rows)
    if n < 4:
        r = [x["rss_mib"] for x in rows] or [0.0]
        return {"start_mib": r[0], "end_mib": r[-1], "growth_mib": r[-1] - r[0], "peak_mib": max(x["hwm_mib"] for x in rows) if rows else 0.0}
    k = max(1, n // 10)
    start = statistics.median(x["rss_mib"] for x in rows[k:2 * k])
    end = statistics.median(x["rss_mib"] for x in rows[-k:])
    out = {"start_mib": start, "end_mib": end, "growth_mib": end - start, "peak_mib": max(x["hwm_mib"] for x in rows)}
    if all(x.get("heap_mib") is not None for x in rows):
        hs = statistics.median(x["heap_mib"] for x in rows[k:2 * k])
        he = statistics.median(x["heap_mib"] for x in rows[-k:])
        out.update(heap_start_mib=hs, heap_end_mib=he, heap_growth_mib=he - hs)
    return out


def window(viewer, count: int, seconds: float, sampler: Sampler, label: str) -> dict:
    """One measurement window with ``count`` clients connected, the first dragging the
    body (viser sends only what changed: a body at rest costs nothing to serve)."""
    clients = Clients(viewer, count, drag=True) if count else None
    try:
        if clients:
            clients.wait_connected(viewer)
        sampler.phase = label
        time.sleep(min(1.0, seconds / 4))               # the connections' first frames
        s0, c0, t0 = viewer.status()["steps"], thread_cpu_seconds(), time.perf_counter()
        b0 = (clients.stats.get("bytes", 0) if clients else 0)
        time.sleep(seconds)
        s1, c1, t1 = viewer.status()["steps"], thread_cpu_seconds(), time.perf_counter()
        b1 = (clients.stats.get("bytes", 0) if clients else 0)
        seen = viewer.status()["clients"]
    finally:
        if clients:
            clients.kill()
    return {"phase": label, "clients": count, "seen": seen, "steps_per_second": (s1 - s0) / (t1 - t0),
            "serving_cpu": serving_cpu(c0, c1) / (t1 - t0), "received_mib_per_s": (b1 - b0) / (t1 - t0) / 2**20,
            "clean_seconds": wait_clean(viewer) if count else 0.0}


def abrupt(viewer, count: int, sampler: Sampler) -> dict:
    """N clients, the first dragging; all killed while the body is held."""
    sampler.phase = "kill mid-drag"
    clients = Clients(viewer, count, drag=True)
    try:
        clients.wait_connected(viewer)
        t0 = time.perf_counter()
        while viewer.status()["grab"] is None:
            if time.perf_counter() - t0 > 60:
                raise RuntimeError("the scripted drag did not grab the body within 60 s")
            time.sleep(0.02)
        time.sleep(0.5)
    finally:
        clients.kill()
    return {"clients": count, "grabbed": True, "clean_seconds": wait_clean(viewer)}


def soak(viewer, count: int, seconds: float, churn: float, sampler: Sampler, quiet: bool) -> dict:
    t_end = time.perf_counter() + seconds
    cycles, cleans, grabs0 = 0, [], viewer.grabs
    while time.perf_counter() < t_end:
        sampler.phase = f"cycle {cycles + 1}"
        clients = Clients(viewer, count, drag=True)
        stalled = cycles % 2 == 1
        try:
            clients.wait_connected(viewer)
            g0, t0 = viewer.grabs, time.perf_counter()
            while viewer.grabs == g0 and time.perf_counter() - t0 < 30:
                time.sleep(0.02)        # the cycle's drag has grabbed the body (a loaded machine connects slowly)
            left = max(0.0, min(churn, t_end - time.perf_counter()))
            if stalled:
                # Every second cycle the clients stop reading half-way (SIGSTOP: the
                # connections stay open, as when a network drops), then are killed.
                time.sleep(left / 2)
                clients.proc.send_signal(signal.SIGSTOP)
                sampler.phase = f"cycle {cycles + 1} stalled"
                time.sleep(left / 2)
            else:
                time.sleep(left)
        finally:
            clients.kill()
        cycles += 1
        cleans.append(wait_clean(viewer))
        if not quiet:
            r = sampler.sample()
            print(f"viewers soak: {r['t']:.0f} s, cycle {cycles}, {viewer.grabs - grabs0} grabs, {r['steps']} steps, "
                  f"RSS {r['rss_mib']:.1f} MiB, cleaned in {cleans[-1] if cleans[-1] is not None else 'never'} s",
                  file=sys.stderr, flush=True)
    return {"cycles": cycles, "grabs": viewer.grabs - grabs0, "clean_seconds": cleans, "memory_trims": viewer.memory_trims}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run(clients: int = 20, seconds: float = 20.0, rounds: int = 2, max_level: int = 5, soak_mode: bool = False,
        churn_seconds: float = 60.0, sample_seconds: float = 2.0, pacing: str | None = None, quiet: bool = True) -> dict:
    from ..errors import InputError
    from ..viewer import Viewer, demo_viewer_simulation

    if clients < 1 or seconds <= 0 or sample_seconds <= 0 or churn_seconds <= 0:
        raise InputError(f"--clients must be >= 1 and --seconds, --sample-seconds, --churn-seconds > 0; got {clients}, {seconds}, "
                         f"{sample_seconds}, {churn_seconds}")
    pacing = pacing or ("on" if soak_mode else "off")
    viewer = Viewer(demo_viewer_simulation(max_level=max_level), port=_free_port()).start()
    viewer.realtime = pacing == "on"
    result = {"clients": clients, "seconds": seconds, "max_level": max_level, "dofs": viewer._cache["dofs"], "pacing": pacing,
              "soak": soak_mode, "cpus": os.cpu_count(), "load_average_start": list(os.getloadavg()) if hasattr(os, "getloadavg") else None}
    sampler = Sampler(viewer, sample_seconds)
    try:
        time.sleep(1.0)
        if soak_mode:
            result["soak_result"] = soak(viewer, clients, seconds, churn_seconds, sampler, quiet)
        else:
            rows = []
            for r in range(rounds):
                for k in (1, clients):
                    rows.append(dict(window(viewer, k, seconds, sampler, f"round {r + 1}, {k} client{'s' if k > 1 else ''}"), round=r + 1))
                    if not quiet:
                        x = rows[-1]
                        print(f"viewers: {x['phase']}: {x['steps_per_second']:.1f} steps/s", file=sys.stderr, flush=True)
            result["windows"] = rows
            one = statistics.median(x["steps_per_second"] for x in rows if x["clients"] == 1)
            many = statistics.median(x["steps_per_second"] for x in rows if x["clients"] == clients)
            result["rate_one"], result["rate_many"] = one, many
            result["ratio"] = many / one if one > 0 else 0.0
            result["abrupt"] = abrupt(viewer, clients, sampler)
        sampler.phase = "end"
        result["error"] = viewer.status()["error"]
        result["steps"] = viewer.status()["steps"]
    finally:
        sampler.stop()
        viewer.close()
    result["memory"] = sampler.rows
    result["memory_growth"] = memory_growth(sampler.rows)
    result["load_average_end"] = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    return result


def check(result: dict, target_ratio: float, max_growth_mib: float) -> str | None:
    """Why the run failed, or None."""
    if result.get("error"):
        return f"the viewer reported an error: {result['error']}"
    g = result["memory_growth"]["growth_mib"]
    if g > max_growth_mib:
        return f"the resident set grew by {g:.1f} MiB after the warm-up (limit {max_growth_mib} MiB)"
    if result["soak"]:
        s = result["soak_result"]
        if any(c is None for c in s["clean_seconds"]):
            return "after a kill, a client or a grab was still there 10 s later"
        if s["grabs"] == 0:
            return "the scripted drag never grabbed the body"
        return None
    if any(w["clean_seconds"] is None or w["seen"] < w["clients"] for w in result["windows"]):
        return "a window lost clients, or its killed clients were still listed 10 s later"
    if result["abrupt"]["clean_seconds"] is None:
        return "clients killed mid-drag left a client or the grab behind for 10 s"
    if result["ratio"] < target_ratio:
        return f"{result['clients']} clients step at {result['ratio']:.2f} x the 1-client rate (target >= {target_ratio})"
    return None


def table(result: dict) -> str:
    la = result.get("load_average_start")
    load = f", load average {la[0]:.1f} at the start" if la else ""
    head = (f"viewers: the demo organ at max_level {result['max_level']} ({result['dofs']} DOFs), N_Rend on, pacing {result['pacing']}; "
            f"{result['clients']} websocket clients (viser's protocol) in a separate process; {result['cpus']} CPUs{load}")
    lines = [head]
    if not result["soak"]:
        lines.append(f"{'round':>5} {'clients':>7} {'steps/s':>8} {'x 1-client':>10} {'serving CPU':>11} {'MiB/s sent':>10} {'cleaned s':>9}")
        one = result["rate_one"]
        for w in result["windows"]:
            lines.append(f"{w['round']:5d} {w['clients']:7d} {w['steps_per_second']:8.1f} {w['steps_per_second'] / one if one else 0:10.2f} "
                         f"{w['serving_cpu']:11.3f} {w['received_mib_per_s']:10.1f} {w['clean_seconds']:9.2f}")
        lines.append(f"median: 1 client {one:.1f} steps/s, {result['clients']} clients {result['rate_many']:.1f} steps/s: "
                     f"{result['ratio']:.2f} x (target >= {result.get('target_ratio', 0.8)})")
        a = result["abrupt"]
        c = f"{a['clean_seconds']:.2f} s" if a["clean_seconds"] is not None else "not within 10 s"
        lines.append(f"{a['clients']} clients killed (SIGKILL) while the first dragged the body: no client and the grab released after {c}")
    else:
        s = result["soak_result"]
        done = [c for c in s["clean_seconds"] if c is not None]
        worst = f"{max(done):.2f} s" if done else "-"
        lines.append(f"soak: {result['seconds']:.0f} s, {s['cycles']} cycles of {result['clients']} clients killed (SIGKILL) and reconnected "
                     f"(every second one silent for its second half first), "
                     f"{s['grabs']} drags, {result['steps']} steps; {len(done)} of {len(s['clean_seconds'])} kills cleaned up "
                     f"(no client, no grab), the slowest in {worst}")
    lines.append(f"{'t s':>7} {'phase':<24} {'clients':>7} {'steps':>8} {'RSS MiB':>8} {'peak MiB':>8} {'in use MiB':>10}")
    rows = result["memory"]
    stride = max(1, len(rows) // 40)
    for r in rows[::stride] + ([rows[-1]] if (len(rows) - 1) % stride else []):
        heap = f"{r['heap_mib']:10.1f}" if r.get("heap_mib") is not None else f"{'-':>10}"
        lines.append(f"{r['t']:7.1f} {r['phase']:<24} {r['clients']:7d} {r['steps']:8d} {r['rss_mib']:8.1f} {r['hwm_mib']:8.1f} {heap}")
    g = result["memory_growth"]
    lines.append(f"resident set after the warm-up {g['start_mib']:.1f} MiB, at the end {g['end_mib']:.1f} MiB "
                 f"(growth {g['growth_mib']:+.2f} MiB), peak {g['peak_mib']:.1f} MiB")
    if g.get("heap_growth_mib") is not None:
        lines.append(f"allocator memory in use after the warm-up {g['heap_start_mib']:.1f} MiB, at the end {g['heap_end_mib']:.1f} MiB "
                     f"(growth {g['heap_growth_mib']:+.2f} MiB)"
                     + (f"; freed memory handed back to the system after the kills: {result['soak_result']['memory_trims']} trims" if result["soak"] else ""))
    return "\n".join(lines)


def main(args) -> int:
    result = run(clients=args.clients, seconds=args.seconds, rounds=args.rounds, max_level=args.max_level, soak_mode=args.soak,
                 churn_seconds=args.churn_seconds, sample_seconds=args.sample_seconds, pacing=args.pacing, quiet=args.quiet)
    why = check(result, args.target_ratio, args.max_growth_mib)
    result["passed"], result["target_ratio"] = why is None, args.target_ratio
    print(table(result))
    print("PASS: " + ("memory flat, every kill cleaned up" if result["soak"] else
                      f"{result['clients']} clients keep {result['ratio']:.0%} of the 1-client rate, memory flat, kills cleaned up")
          if why is None else f"FAIL: {why}")
    if args.json:
        from ..io import write_json_atomic

        write_json_atomic(args.json, result, default=float)
        print(f"wrote {args.json}")
    return 0 if why is None else 1
