"""Many viewers at once, the shortened ``octoflex bench viewers``: 20 websocket clients
speaking viser's protocol (octoflex.bench.viewer_clients, a separate process) on one
viewer; the serving threads' cost, the step rate against one client, abrupt disconnects
(SIGKILL mid-drag, SIGSTOP) that leave no client, no grab and no memory behind; and the
warning when the viewer serves beyond loopback. Bounded to about a minute."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import time

import pytest

pytest.importorskip("viser")
pytest.importorskip("websockets")

from octoflex.bench import viewers  # noqa: E402
from octoflex.bench.soak import memory_kib  # noqa: E402


@pytest.fixture
def viewer():
    from octoflex.viewer import Viewer, demo_viewer_simulation

    v = Viewer(demo_viewer_simulation(max_level=3), port=viewers._free_port()).start()
    v.realtime = False
    try:
        yield v
    finally:
        v.close()


def rss_mib() -> float:
    return memory_kib()["rss_kib"] / 1024


@pytest.mark.timeout(240, method="thread")
def test_twenty_clients_keep_the_rate_and_cost_little_to_serve(viewer):
    sampler = viewers.Sampler(viewer, 1.0)
    try:
        rows = [viewers.window(viewer, k, 3.0, sampler, f"{k}") for _ in range(2) for k in (1, 20)]
    finally:
        sampler.stop()
    for w in rows:
        assert w["seen"] == w["clients"], w
        assert w["clean_seconds"] is not None, f"killed clients still listed 10 s later: {w}"
        assert w["received_mib_per_s"] > 0, f"the clients received no frames: {w}"
    one = [w for w in rows if w["clients"] == 1]
    many = [w for w in rows if w["clients"] == 20]
    # Twenty clients receive twenty times the frames of one ...
    assert sum(w["received_mib_per_s"] for w in many) > 8 * sum(w["received_mib_per_s"] for w in one), rows
    # ... for little CPU on the serving threads (viser's event loop and thread pool, the
    # publish thread): about a tenth of a core for twenty clients on the development machine.
    assert max(w["serving_cpu"] for w in many) < 0.35, rows
    # The rate: the bench checks the 80 % target on a quiet machine; on a machine shared
    # with other jobs the windows' rates move by tens of percent, so the test asks half.
    ratio = sum(w["steps_per_second"] for w in many) / sum(w["steps_per_second"] for w in one)
    assert ratio > 0.5, rows
    assert viewer.status()["error"] == ""


@pytest.mark.timeout(240, method="thread")
def test_clients_killed_or_stalled_mid_drag_leave_nothing_behind(viewer):
    # Killed (SIGKILL, no close handshake) while the first client holds the body.
    a = viewers.abrupt(viewer, 20, viewers.Sampler(viewer, 5.0))
    assert a["clean_seconds"] is not None and a["clean_seconds"] < 10, a
    assert viewer.status()["grab"] is None and viewer.status()["clients"] == 0
    # Connect-kill cycles, the first client dragging: memory levels off. The warm-up ends
    # when the thread count stops changing (it does not change: the viewer's per-client
    # callbacks run on viser's event loop, not on its thread pool); then three cycles, the
    # last one stalled first, may not grow the resident set.
    import threading

    def cycle(stall=False):
        c = viewers.Clients(viewer, 20, drag=True)
        c.wait_connected(viewer)
        t0 = time.perf_counter()
        while viewer.status()["grab"] is None and time.perf_counter() - t0 < 30:
            time.sleep(0.02)
        if stall:
            # Stalled: the connections stay open and read nothing (as when a network
            # drops); the viewer goes on stepping and its memory does not follow the frames.
            c.proc.send_signal(signal.SIGSTOP)
            before, s0 = rss_mib(), viewer.status()["steps"]
            time.sleep(4.0)
            assert viewer.status()["steps"] > s0 + 20
            assert rss_mib() - before < 8.0
        else:
            time.sleep(1.0)
        c.kill()
        assert viewers.wait_clean(viewer) is not None, viewer.status()
        return rss_mib(), threading.active_count()

    threads = [cycle()[1]]
    for _ in range(6):
        threads.append(cycle()[1])
        if threads[-1] == threads[-2]:
            break
    marks = [cycle()[0], cycle()[0], cycle(stall=True)[0]]
    assert marks[-1] - marks[0] < 12.0, (marks, threads)
    assert viewer.grabs >= 4
    assert viewer.status()["error"] == ""


@pytest.mark.timeout(180, method="thread")
def test_departed_clients_leave_no_thread_object_or_memory_behind(viewer):
    """Waves of 20 clients, the first dragging, killed: after each wave the viewer has
    the threads it had before any client and the Python objects it had after the first
    wave, it handed the freed memory back, and its resident set did not climb.

    Two causes of the soak's growth (about 2 MiB a connect-kill cycle) are checked here:
    per-client callbacks run as jobs on viser's thread pool grew it by a thread or two a
    wave (up to 32, each with a share of glibc's arenas), and the memory a wave freed stayed
    in those arenas unless the viewer trims them (``serve.release_freed_memory``)."""
    import gc
    import threading

    from octoflex.serve import release_freed_memory

    def wave() -> None:
        trims = viewer.memory_trims
        viewer.paused = False
        c = viewers.Clients(viewer, 20, drag=True)
        c.wait_connected(viewer)
        t0 = time.perf_counter()
        while viewer.status()["grab"] is None and time.perf_counter() - t0 < 30:
            time.sleep(0.02)
        time.sleep(0.5)
        c.kill()
        viewer.paused = True          # no frame in flight when the resident set is read
        assert viewers.wait_clean(viewer) is not None, viewer.status()
        t0 = time.perf_counter()
        while viewer.memory_trims == trims and time.perf_counter() - t0 < 10:
            time.sleep(0.05)
        if can_trim:
            assert viewer.memory_trims > trims, "the viewer did not hand the freed memory back after the clients left"

    def objects() -> int:
        gc.collect()
        return len(gc.get_objects())

    time.sleep(1.0)
    viewer.paused = True
    time.sleep(0.2)
    can_trim = release_freed_memory()
    threads, before = threading.active_count(), rss_mib()
    wave()                                   # the first wave builds viser's lazy state
    first, after_first = objects(), rss_mib()
    assert threading.active_count() == threads, [t.name for t in threading.enumerate()]
    marks = []
    for _ in range(3):
        wave()
        # No thread per wave: with the callbacks on viser's pool this is 16 instead of 5.
        assert threading.active_count() == threads, [t.name for t in threading.enumerate()]
        # (On a loaded machine the last clients' teardown can still be in flight: give it
        # a few seconds to settle before counting; a leak does not settle.)
        t0, d = time.perf_counter(), objects() - first
        while abs(d) >= 20 and time.perf_counter() - t0 < 5:
            time.sleep(0.25)
            d = objects() - first
        marks.append((d, rss_mib() - after_first))
    # A client leaves nothing in Python: less than one object per client per wave.
    assert all(abs(d) < 20 for d, _ in marks), (before, after_first, marks)
    # The resident set, paused and trimmed after each wave, does not climb from wave to wave.
    # (Against the paused, trimmed state before any client it stands about 10 MiB higher,
    # the first wave's lazy state, and 14-20 MiB higher without the trim: too close to the
    # noise of a loaded machine to assert here; docs/bench/viewers-soak.md has the numbers.)
    assert max(r for _, r in marks) < 6.0, (before, after_first, marks)
    assert viewer.grabs >= 4


def test_the_bench_command_soak_says_pass(capsys):
    from octoflex.cli import main

    rc = main(["bench", "viewers", "--soak", "--clients", "4", "--seconds", "6", "--churn-seconds", "3", "--max-level", "2",
               "--sample-seconds", "1", "--quiet"])
    out = capsys.readouterr().out
    assert rc == 0, out
    # Two cycles on a quiet machine; one where connecting takes most of the 6 s.
    cycles = re.search(r"(\d+) cycles? of 4 clients", out)
    assert "PASS: memory flat, every kill cleaned up" in out and cycles and int(cycles.group(1)) >= 1, out


def test_serving_beyond_loopback_says_who_controls_the_simulation():
    from octoflex.serve import exposure_warning, is_loopback

    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost") and is_loopback("127.0.0.2")
    assert not is_loopback("0.0.0.0") and not is_loopback("::")
    assert exposure_warning("127.0.0.1", 8080) is None
    w = exposure_warning("0.0.0.0", 8080)
    assert "anyone who can reach this port controls the simulation" in w and "--host 127.0.0.1" in w


def test_view_on_all_interfaces_prints_the_warning():
    port = viewers._free_port()
    proc = subprocess.Popen([sys.executable, "-m", "octoflex.cli", "view", "--max-level", "2", "--host", "0.0.0.0", "--port", str(port)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines = []
    try:
        t0 = time.time()
        while time.time() - t0 < 120:
            line = proc.stdout.readline()
            if not line:
                break
            lines.append(line)
            if line.startswith("octoflex viewer: http://"):
                break
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    text = "".join(lines)
    assert f"octoflex: warning: serving on 0.0.0.0:{port}, beyond this machine: anyone who can reach this port controls" in text, text
