import os
from pathlib import Path

import numpy as np
import pytest

import octoflex as of

ROOT = Path(__file__).resolve().parent.parent
# The repository's data files (data/PROVENANCE.md): present in every checkout, so a test
# that needs one fails when it is missing instead of skipping.
DATA = ROOT / "data"

# Per-test timeout (pytest-timeout, a test tool `make test` installs): a hang fails the run
# at that test instead of stalling it. The "thread" method, because a hang inside Rust holds
# the main thread, where a SIGALRM handler (the "signal" method) would never run: the
# watchdog thread prints every thread's stack and ends the run. The slowest test takes
# about 35 s on 2 idle cores; a test that needs longer says so with its own marker.
# `pytest --timeout N` overrides this default.
TEST_TIMEOUT_S = 300


def _timeout_plugin(config) -> bool:
    return config.pluginmanager.hasplugin("timeout")


def pytest_configure(config):
    if not _timeout_plugin(config):
        config.addinivalue_line("markers", "timeout(seconds, method): per-test timeout (pytest-timeout; not installed here)")


def pytest_collection_modifyitems(config, items):
    if not _timeout_plugin(config) or config.getoption("timeout", None) is not None:
        return
    for item in items:
        if item.get_closest_marker("timeout") is None:
            item.add_marker(pytest.mark.timeout(TEST_TIMEOUT_S, method="thread"))


def pytest_report_header(config):
    if _timeout_plugin(config):
        return f"per-test timeout: {TEST_TIMEOUT_S} s unless marked (pytest-timeout, thread method)"
    return "per-test timeout: none (pytest-timeout is not installed; `make test` installs it)"


def data_file(name: str) -> Path:
    p = DATA / name
    if not p.is_file():
        pytest.fail(f"{p} is missing: it is part of the repository (data/PROVENANCE.md); restore it with git checkout -- data")
    return p


def unit_beam(level: int, **kw) -> of.Simulation:
    """The paper's cube beam with the linear law (the reference values are linear)."""
    body = of.Body.box_([0, 0, 0], [1, 1, 1], max_level=level, root=([0, 0, 0], 1.0))
    kw.setdefault("law", "linear")
    sim = of.Simulation(body, of.Material(young=1e5, poisson=0.3, density=1000.0), **kw)
    sim.fix_box([-1, -1, -1], [0, 2, 2])
    return sim


def inclusion_strain(body, regions) -> float:
    """Vertical strain in the middle of the unit cube ``body`` (between z = 0.375 and 0.625),
    its bottom fixed and its top pressed at the centre, with E = 1e4 Pa and ``regions``."""
    sim = of.Simulation(body, of.Material(young=1e4, poisson=0.3), law="linear", regions=regions)
    sim.fix_box([-1, -1, -1], [2, 2, 1e-9])
    sim.add_force([0.5, 0.5, 1.0], [0, 0, -5.0])
    sim.solve_static()
    u = sim.probe(np.array([[0.5, 0.5, 0.375], [0.5, 0.5, 0.625]]))
    return (u[1, 2] - u[0, 2]) / 0.25


@pytest.fixture
def sphere_mesh():
    from octoflex.shapes import icosphere

    return icosphere(4, radius=0.4, center=(0.51, 0.49, 0.5))
