"""The same inputs give bit-for-bit the same results with 1 and 2 threads (every basis,
static and dynamic, CG and direct). Each run is a fresh interpreter with
RAYON_NUM_THREADS set, so the rayon pool really has that size."""

import hashlib
import json
import os
import subprocess
import sys

import pytest

SCRIPT = r"""
import hashlib, json, sys
import numpy as np
import octoflex as of
from octoflex.cli import demo_simulation

out = {}
for basis in ["nodal", "jacobi", "hierarchical", "bpx", "multigrid"]:
    sim, spring, anchor = demo_simulation(4)
    sim.basis = basis
    sim.tolerance = 1e-6
    sim.max_iterations = 400
    h = hashlib.sha256()
    for k in range(6):
        sim.set_spring_target(spring, (anchor + [0, 0.002 * k, 0.003 * k]).tolist())
        info = sim.step(0.01)
        h.update(sim.displacement.tobytes()); h.update(sim.velocity.tobytes())
        h.update(np.float64(info["residual"]).tobytes()); h.update(np.int64(info["iterations"]).tobytes())
    try:
        sim.solve_static()
    except of.ConvergenceError:  # the plain bases may need more; the iterate is compared anyway
        pass
    h.update(sim.displacement.tobytes())
    out[basis] = h.hexdigest()
sim.solve_static_direct()
out["direct"] = hashlib.sha256(sim.displacement.tobytes()).hexdigest()
b = sim.body
out["body"] = hashlib.sha256(b.fill(b.max_level).tobytes() + b.node_positions().tobytes()).hexdigest()
json.dump(out, sys.stdout)
"""


def run_with_threads(n: int) -> dict:
    env = dict(os.environ, RAYON_NUM_THREADS=str(n))
    r = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def test_one_and_two_threads_give_identical_bits():
    one, two = run_with_threads(1), run_with_threads(2)
    assert set(one) == {"nodal", "jacobi", "hierarchical", "bpx", "multigrid", "direct", "body"}
    diff = [k for k in one if one[k] != two[k]]
    assert not diff, f"results differ between 1 and 2 threads for: {diff}"


def test_thread_count_really_changes_the_pool():
    # Guards the test above: RAYON_NUM_THREADS reaches the library's pool.
    code = "import octoflex._core as c; print(c.machine_limits(triad_mib=1, matmul_n=64, repeats=1)['threads'])"
    for n in (1, 2):
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           env=dict(os.environ, RAYON_NUM_THREADS=str(n)), timeout=120)
        assert r.returncode == 0, r.stderr
        assert int(r.stdout.strip()) == n
