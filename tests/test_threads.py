"""One Simulation shared by threads: steps and changes take turns, reads never wait for a
step in flight and only ever see the state of a completed step."""

import hashlib
import threading
import time

import numpy as np
import pytest

import octoflex as of

DT = 0.01
STEPPERS, READERS = 4, 4
STEPS_EACH, READS_EACH = 250, 2250  # 10 000 calls in all
PROBE = np.array([[1.0, 0.125, 0.125], [0.5, 0.0, 0.25]])


def beam(**kw):
    body = of.Body.box_([0, 0, 0], [1, 0.25, 0.25], max_level=3)
    sim = of.Simulation(body, of.Material(young=1e5, poisson=0.3, density=1000.0), tolerance=1e-6, gravity=[0, 0, -9.81], law="linear", **kw)
    sim.fix_box([-1, -1, -1], [0.01, 1, 1])
    return sim


def digest(a) -> str:
    a = np.asarray(a)
    assert a.dtype == np.float64
    return hashlib.blake2b(np.ascontiguousarray(a).tobytes(), digest_size=16).hexdigest()


def energies_key(e: dict) -> tuple:
    return (e["kinetic"], e["elastic"], e["spring"], e["gravity"])


def reference(steps: int):
    """The states a single thread goes through: the only ones a shared run may show."""
    sim = beam()
    states = {"surface": set(), "displacement": set(), "probe": set(), "energies": set(), "time": []}

    def record():
        states["surface"].add(digest(sim.deformed_surface()))
        states["displacement"].add(digest(sim.displacement))
        states["probe"].add(digest(sim.probe(PROBE)))
        states["energies"].add(energies_key(sim.energies()))

    record()
    for _ in range(steps):
        states["time"].append(sim.step(DT)["time"])
        record()
    return states, digest(sim.deformed_surface())


def test_four_steppers_four_readers_see_only_completed_steps():
    total = STEPPERS * STEPS_EACH
    ref, final = reference(total)
    sim = beam()
    start = threading.Barrier(STEPPERS + READERS)
    errors: list[BaseException] = []
    step_times: list[float] = []
    seen: list[str] = []
    lock = threading.Lock()
    # Steps completed so far: the readers spread their reads over the whole run.
    progress = threading.Condition()
    steps_done = [0]

    def stepper():
        try:
            start.wait()
            times = []
            for _ in range(STEPS_EACH):
                times.append(sim.step(DT)["time"])
                with progress:
                    steps_done[0] += 1
                    progress.notify_all()
            with lock:
                step_times.extend(times)
        except BaseException as e:  # noqa: BLE001 - reported below
            errors.append(e)
            with progress:
                steps_done[0] = total  # a failed stepper must not leave the readers waiting
                progress.notify_all()

    def reader(k: int):
        try:
            start.wait()
            mine = []
            for i in range(READS_EACH):
                with progress:
                    progress.wait_for(lambda: steps_done[0] >= i * total // READS_EACH, timeout=30)
                what = (i + k) % 5
                if what == 0:
                    d = digest(sim.deformed_surface())
                    assert d in ref["surface"], "a surface no completed step had"
                    mine.append(d)
                elif what == 1:
                    assert digest(sim.displacement) in ref["displacement"], "a displacement no completed step had"
                elif what == 2:
                    assert digest(sim.probe(PROBE)) in ref["probe"], "a probe no completed step had"
                elif what == 3:
                    assert energies_key(sim.energies()) in ref["energies"], "energies no completed step had"
                else:
                    t = sim.time
                    assert t == 0.0 or t in ref["time"], f"time {t} of no completed step"
            with lock:
                seen.extend(mine)
        except BaseException as e:  # noqa: BLE001 - reported below
            errors.append(e)

    threads = [threading.Thread(target=stepper) for _ in range(STEPPERS)]
    threads += [threading.Thread(target=reader, args=(k,)) for k in range(READERS)]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert not any(t.is_alive() for t in threads), "a thread hung"
    assert not errors, errors[:3]
    assert time.perf_counter() - t0 < 30
    # Every step ran once, from the state the one before left: the single-thread times.
    assert sorted(step_times) == ref["time"]
    assert digest(sim.deformed_surface()) == final
    # The readers ran alongside the steps, not only before or after them.
    assert len(set(seen)) > 10


def long_step_sim():
    """A step of a few tenths of a second: budget mode, 600 Jacobi-CG iterations."""
    body = of.Body.box_([0, 0, 0], [1, 0.25, 0.25], max_level=5)
    sim = of.Simulation(body, of.Material(), basis="jacobi", tolerance=0.0, max_iterations=600, gravity=[0, 0, -9.81], law="linear")
    sim.fix_box([-1, -1, -1], [0.01, 1, 1])
    return sim


def busy(sim) -> bool:
    """Whether another thread holds the simulation, asked without changing anything: a
    step of -1 s is refused as bad input once it gets the simulation."""
    try:
        sim.step(-1.0, blocking=False)
    except of.BusyError:
        return True
    except of.InputError:
        return False
    raise AssertionError("a step of -1 s was accepted")


def test_reads_during_a_step_return_the_last_completed_state_without_waiting():
    for _attempt in range(3):
        sim = long_step_sim()
        before = (sim.time, digest(sim.deformed_surface()), digest(sim.displacement), digest(sim.probe(PROBE)))
        done = threading.Event()
        worker = threading.Thread(target=lambda: (sim.step(1.0), done.set()))
        worker.start()
        deadline = time.monotonic() + 20
        while not busy(sim) and not done.is_set():
            assert time.monotonic() < deadline, "the step neither started nor ended"
        if done.is_set():
            worker.join()
            continue
        during = (sim.time, digest(sim.deformed_surface()), digest(sim.displacement), digest(sim.probe(PROBE)))
        still_busy = busy(sim)  # the only step was in flight before and after the reads
        worker.join(timeout=60)
        assert done.is_set()
        if not still_busy:
            continue
        assert during == before
        assert sim.time == 1.0 and digest(sim.deformed_surface()) != before[1]
        assert not busy(sim)
        return
    pytest.fail("three long steps ended before the reads could be made during them")


def test_blocking_false_raises_busy_error_while_another_thread_steps():
    sim = long_step_sim()
    started = threading.Event()

    def steps():
        started.set()
        for _ in range(3):
            sim.step(1.0)

    worker = threading.Thread(target=steps)
    worker.start()
    started.wait()
    deadline = time.monotonic() + 20
    raised = None
    while raised is None and time.monotonic() < deadline and worker.is_alive():
        for call in (lambda: sim.step(1.0, blocking=False), lambda: sim.solve_static(blocking=False)):
            try:
                call()
            except of.BusyError as e:
                raised = e
    # A blocking call waits its turn instead and then runs.
    info = sim.step(1.0)
    worker.join(timeout=60)
    assert raised is not None, "no BusyError while another thread was stepping"
    assert isinstance(raised, of.OctoflexError) and isinstance(raised, RuntimeError)
    assert "another thread" in str(raised) and "blocking=True" in str(raised)
    assert info["iterations"] == 600


def test_changes_from_other_threads_take_turns_with_steps():
    sim = beam()
    spring = sim.add_spring([1.0, 0.125, 0.125], [1.0, 0.125, 0.3], 50.0)
    errors = []

    def stepper():
        try:
            for _ in range(200):
                sim.step(DT)
        except BaseException as e:  # noqa: BLE001
            errors.append(e)

    def mover():
        try:
            for i in range(200):
                sim.set_spring_target(spring, [1.0, 0.125, 0.3 + 0.001 * i])
                sim.fixed_mask()
                sim.gravity = [0.0, 0.0, -9.81 - 0.001 * i]
        except BaseException as e:  # noqa: BLE001
            errors.append(e)

    threads = [threading.Thread(target=f) for f in (stepper, stepper, mover)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert not errors, errors[:3]
    assert sim.time == pytest.approx(400 * DT)


def test_adaptive_simulation_is_shared_the_same_way():
    body = of.Body.box_([0, 0, 0], [1, 0.25, 0.25], max_level=3)
    sim = of.Simulation(body, of.Material(), tolerance=1e-6, adaptive=of.AdaptiveParams(interval=2))
    sim.fix_box([-1, -1, -1], [0.01, 1, 1])
    sim.gravity = [0, 0, -9.81]
    errors, surfaces = [], []

    def stepper():
        try:
            for _ in range(50):
                sim.step(DT)
        except BaseException as e:  # noqa: BLE001
            errors.append(e)

    def reader():
        try:
            for _ in range(300):
                surfaces.append(sim.deformed_surface().shape)
                sim.time
                sim.dofs
        except BaseException as e:  # noqa: BLE001
            errors.append(e)

    threads = [threading.Thread(target=f) for f in (stepper, stepper, reader, reader)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert not errors, errors[:3]
    assert sim.time == pytest.approx(100 * DT)
    assert set(surfaces) == {(len(body.surface_vertices), 3)}
