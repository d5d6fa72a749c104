"""A short soak (the 100 000-step figures are in docs/bench/soak.md)."""

import numpy as np

from octoflex.bench import soak
from octoflex.cli import demo_simulation, main


def energy_bounds(r: dict, push_distance=0.02, push_force=0.5, push_stiffness=80.0, tip_stiffness=40.0) -> tuple[float, float]:
    """What the soak's total energy (kinetic + elastic + spring + gravity, J) can be for a
    run whose displacements stay below max |u| = r["max_u"]: gravity's energy is
    -Σ m_i g·u_i >= -m g max|u| and the other terms are >= 0 (the lower bound is exact);
    above, the springs hold at most ½ k (offset + max|u|)² (the push spring's target is
    up to push_distance off its rest point, the demo's tip spring's on it) and the loads
    can have given the body at most (m g + the push force) max|u| of work each. A step
    scheme that pumps energy in (a velocity blow-up at bounded displacement, which the
    displacement bound does not see) passes the upper bound."""
    sim, _, _ = demo_simulation(r["max_level"])
    m = sim.material.density * sim.body.fill_volume(r["max_level"])
    u = r["max_u"]
    gravity = m * 9.81 * u
    springs = 0.5 * push_stiffness * (push_distance + u) ** 2 + 0.5 * tip_stiffness * u ** 2
    return -gravity, springs + 2 * (gravity + push_force * u)


def test_short_soak_is_finite_bounded_and_flat():
    r = soak.run(2000, seed=3, max_level=4, windows=4)
    assert soak.check(r, bound=0.2, max_growth_mib=16.0) is None, r["failure"]
    assert r["steps"] == 2000 and r["rejected_steps"] == 0
    assert 0 < r["max_u"] < 0.2
    lo, hi = energy_bounds(r)
    assert lo <= r["energy_min"] <= r["energy_max"] <= hi, (lo, r["energy_min"], r["energy_max"], hi)
    for row in r["rows"]:
        assert lo <= row["energy_min"] <= row["energy_max"] <= hi, row
    assert len(r["rows"]) == 4 and r["memory_end"]["rss_kib"] > 0
    assert [row["steps"] for row in r["rows"]] == [500, 1000, 1500, 2000]
    table = soak.table(r)
    assert "memory after the first window" in table and "2000 steps in" in table and "0 rejected" in table


def test_soak_command_says_pass_or_fail(capsys):
    assert main(["bench", "soak", "--steps", "300", "--max-level", "3", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "PASS: finite, bounded, memory flat" in out and "FAIL" not in out, out
    assert main(["bench", "soak", "--steps", "300", "--max-level", "3", "--quiet", "--bound", "1e-5"]) == 1
    out = capsys.readouterr().out
    assert "FAIL: step" in out and "over the bound 1e-05 m" in out and "PASS" not in out, out


def test_soak_reports_a_violated_bound():
    r = soak.run(100, seed=0, max_level=3, bound=1e-5)
    why = soak.check(r, bound=1e-5, max_growth_mib=16.0)
    assert why is not None and "over the bound" in why
    assert r["failure"] == why and r["steps"] < 100
