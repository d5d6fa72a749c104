"""Two bodies in one World from Python: stacked cubes on a floor do not pass through each
other, the contact force is reported per pair (equal and opposite), and bad inputs (the
same simulation twice, overlapping bodies, bad parameters) are refused with the fix."""

from __future__ import annotations

import numpy as np
import pytest

import octoflex as of


def cube(lo, side, level=2):
    hi = [c + side for c in lo]
    body = of.Body.box_(lo, hi, max_level=level, root=(lo, side))
    mat = of.Material(young=2e4, poisson=0.3, density=1000.0, rayleigh_mass=2.0, rayleigh_stiffness=0.01)
    return of.Simulation(body, mat, law="corotational", gravity=[0, 0, -9.81])


def test_stacked_cubes_do_not_pass_through():
    lower, upper = cube([0, 0, 0], 0.1), cube([0.025, 0.015, 0.101], 0.06)
    world = of.World([lower, upper])
    assert len(world) == 2 and world.bodies[0] is lower and world.bodies[1] is upper
    world.add_obstacle("floor", "plane", point=[0, 0, -0.001], normal=[0, 0, 1], friction=0.3)
    assert world.contacts() == []
    touched = False
    for _ in range(60):
        info = world.step(0.01)
        (p,) = info["pairs"]
        assert (p["a"], p["b"]) == (0, 1)
        assert p["max_penetration"] <= info["tolerance"], info
        touched |= p["points"] > 0
    assert touched
    assert lower.time == pytest.approx(0.6) and upper.time == pytest.approx(0.6)
    # The lower cube carries the upper one (pushed down by it: force of b on a along -z).
    weight_upper = upper.total_mass() * 9.81
    force = np.asarray(world.contacts()[0]["force"])
    assert abs(-force[2] / weight_upper - 1) < 0.1, force
    # The floor touches the lower cube only.
    assert upper.contacts()["floor"]["points"] == 0
    assert lower.contacts()["floor"]["force"][2] > (lower.total_mass() * 9.81)
    # The states seen from Python moved with the world's steps: the upper cube fell onto
    # the lower one, which its weight squeezes by a few mm.
    assert 0.09 < upper.deformed_surface()[:, 2].min() < 0.1


def test_bad_inputs_are_refused_with_the_fix():
    a = cube([0, 0, 0], 0.1)
    with pytest.raises(of.InputError, match="added twice"):
        of.World([a, a])
    with pytest.raises(of.InputError, match="interpenetrating"):
        of.World([a, cube([0.05, 0.05, 0.05], 0.1)])
    w = of.World([a])
    late = cube([0.3, 0, 0], 0.1)
    late.step(0.01)
    with pytest.raises(of.InputError, match="at t ="):
        w.add(late)
    assert len(w) == 1
    with pytest.raises(of.InputError, match="stiffness_factor"):
        w.set_contact(stiffness_factor=-1)
    with pytest.raises(of.InputError, match="time step"):
        w.step(0.0)
