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


def test_a_restored_run_with_a_pressing_tool_and_a_held_grasp_continues_bit_for_bit(tmp_path):
    """Obstacles (a mesh among them), the contact multipliers, a grasp and the haptic models
    are in the state file: continuing after load_state equals the run that never stopped."""
    body = of.Body.box_([0, 0, 0], [0.1, 0.1, 0.1], max_level=3)
    mat = of.Material(young=1e5, poisson=0.3, density=1000.0, rayleigh_mass=0.1, rayleigh_stiffness=0.01)
    a = of.Simulation(body, mat, gravity=[0, 0, -9.81])
    a.set_contact(haptics=True)
    a.add_obstacle("floor", "plane", point=[0, 0, -1e-6], normal=[0, 0, 1], friction=0.3)
    a.add_obstacle("tool", "sphere", center=[0.03, 0.05, 0.13], radius=0.03, friction=0.2, motion="driven")
    # A closed mesh (a cube) as box-shaped jaws over the other half of the top.
    v = np.array([[(k & 1), (k >> 1) & 1, (k >> 2) & 1] for k in range(8)], float) * [0.03, 0.06, 0.02] + [0.06, 0.02, 0.1005]
    f = np.array([[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4],
                  [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]], dtype=np.int64)
    a.add_obstacle("jaws", "mesh", vertices=v, triangles=f, motion="driven")
    jaws0 = np.array([0.075, 0.05, 0.1105])  # the reference point: the centre of the bounding box
    for _ in range(15):
        a.step(0.01)
    n = a.grasp("jaws")
    assert n > 0

    def drive(sim, k):
        sim.set_obstacle_pose("tool", [0.03, 0.05, 0.1298 - 2e-4 * k])
        sim.set_obstacle_pose("jaws", jaws0 + [0, 0, 1e-4 * k])

    for k in range(10):
        drive(a, k)
        a.step(0.01)
    assert a.contacts()["tool"]["points"] > 0 and a.contacts()["jaws"]["grasped"] == n
    of.save_state(a, tmp_path / "held.state")
    b = of.load_state(tmp_path / "held.state")
    assert b.grasped_points("jaws") == n and b.contacts() == a.contacts()
    assert b.to_bytes() == a.to_bytes()
    for k in range(10, 20):
        drive(a, k)
        drive(b, k)
        ia, ib = a.step(0.01), b.step(0.01)
        assert ia["iterations"] == ib["iterations"]
        assert np.array_equal(a.tool_force("tool"), b.tool_force("tool"))
        assert np.array_equal(a.tool_force("jaws"), b.tool_force("jaws"))
    assert np.array_equal(a.displacement, b.displacement)
    assert np.array_equal(a.velocity, b.velocity)
    assert np.array_equal(a.deformed_surface(), b.deformed_surface())
    pose = [0.03, 0.05, 0.1298 - 2e-4 * 19.5]
    assert a.haptic_model("tool").force(pose) == b.haptic_model("tool").force(pose)
    assert a.haptic_model("jaws").force(jaws0) == b.haptic_model("jaws").force(jaws0)
