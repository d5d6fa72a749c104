"""The realtime bench's liver load: 0.5 N spread over the surface vertices near the tip."""

import numpy as np
import pytest

from octoflex.bench import realtime as rt


def octahedron():
    v = np.array([[1.0, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]]) * 0.01
    t = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    return v, t


def test_shares_are_area_weighted_and_sum_to_one():
    v, t = octahedron()
    # Radius 1.5 cm from the tip (1, 0, 0) cm: the tip and its 4 neighbours, not (-1, 0, 0).
    shares = dict(rt.liver_load_shares(v, t, radius=0.015))
    assert sorted(shares) == [0, 2, 3, 4, 5]
    assert sum(shares.values()) == pytest.approx(1.0, abs=1e-15)
    # Every vertex of the octahedron has the same area: equal shares.
    assert all(s == pytest.approx(0.2) for s in shares.values())
    # Radius 0: the tip alone (the former point load).
    assert rt.liver_load_shares(v, t, radius=0.0) == [(0, 1.0)]


def test_liver_load_is_spread_over_the_tip_patch():
    v, t = rt.liver_surface()
    shares = rt.liver_load_shares(v, t)
    tip = v[int(np.argmax(v[:, 0]))]
    assert len(shares) > 20
    assert sum(s for _, s in shares) == pytest.approx(1.0)
    assert max(s for _, s in shares) < 0.1
    assert all(np.linalg.norm(v[i] - tip) <= rt.LOAD_RADIUS for i, _ in shares)
