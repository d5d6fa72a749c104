"""Save and restore (issue 7): bit-for-bit continuation, damaged files refused."""

import numpy as np
import pytest

import octoflex as of
from octoflex.errors import InputError, StateFileError


def make_sim():
    body = of.Body.box_([0, 0, 0], [1.0, 0.5, 0.4], max_level=4, root=([0, 0, 0], 1.0))
    sim = of.Simulation(body, of.Material(young=2e4, poisson=0.4, density=1000.0, rayleigh_stiffness=0.01, rayleigh_mass=0.2),
                        basis="multigrid", tolerance=1e-3, max_iterations=40, gravity=[0, 0, -9.81])
    sim.fix_box([-1, -1, -1], [0.05, 2, 2])
    sim.add_force([0.95, 0.25, 0.2], [0, 1.0, -2.0])
    s = sim.add_spring([0.9, 0.25, 0.35], [1.0, 0.3, 0.5], 500.0)
    return sim, s


def test_continuing_a_restored_run_is_bit_for_bit(tmp_path):
    a, spring = make_sim()
    for _ in range(5):
        a.step(0.01)
    of.save_state(a, tmp_path / "run.state")
    b = of.load_state(tmp_path / "run.state")
    assert b.basis == "multigrid" and b.time == a.time and b.dofs == a.dofs
    for k in range(8):
        a.set_spring_target(spring, [1.0, 0.3, 0.5 + 0.01 * k])
        b.set_spring_target(spring, [1.0, 0.3, 0.5 + 0.01 * k])
        ia, ib = a.step(0.01), b.step(0.01)
        assert ia["iterations"] == ib["iterations"]
    assert np.array_equal(a.displacement, b.displacement)
    assert np.array_equal(a.velocity, b.velocity)
    assert np.array_equal(a.deformed_surface(), b.deformed_surface())


def test_truncated_corrupted_and_missing_state_files_are_refused(tmp_path):
    a, _ = make_sim()
    data = a.to_bytes()
    p = tmp_path / "s.state"
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(StateFileError, match="truncated"):
        of.load_state(p)
    bad = bytearray(data)
    bad[len(bad) // 2] ^= 0xFF
    p.write_bytes(bytes(bad))
    with pytest.raises(StateFileError, match="corrupted"):
        of.load_state(p)
    p.write_bytes(b"v 0 0 0\nv 1 0 0\n")
    with pytest.raises(StateFileError, match="not an octoflex state file"):
        of.load_state(p)
    with pytest.raises(InputError, match="does not exist"):
        of.load_state(tmp_path / "nope.state")
