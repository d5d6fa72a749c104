"""A short soak (the 100 000-step figures are in docs/bench/soak.md)."""

import numpy as np

from octoflex.bench import soak


def test_short_soak_is_finite_bounded_and_flat():
    r = soak.run(2000, seed=3, max_level=4, windows=4)
    assert soak.check(r, bound=0.2, max_growth_mib=16.0) is None, r["failure"]
    assert r["steps"] == 2000 and r["rejected_steps"] == 0
    assert 0 < r["max_u"] < 0.2 and np.isfinite([r["energy_min"], r["energy_max"]]).all()
    assert len(r["rows"]) == 4 and r["memory_end"]["rss_kib"] > 0
    assert "PASS" not in soak.table(r) and "memory after the first window" in soak.table(r)


def test_soak_reports_a_violated_bound():
    r = soak.run(100, seed=0, max_level=3, bound=1e-5)
    why = soak.check(r, bound=1e-5, max_growth_mib=16.0)
    assert why is not None and "over the bound" in why
