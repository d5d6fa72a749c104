import os
from pathlib import Path

import numpy as np
import pytest

import octoflex as of

ROOT = Path(__file__).resolve().parent.parent
SHARED_DATA = ROOT.parent / "shared" / "data"


def shared_mesh(name: str) -> Path:
    p = SHARED_DATA / name
    if not p.exists():
        pytest.skip(f"{p} not present (shared data is optional)")
    return p


def unit_beam(level: int, **kw) -> of.Simulation:
    """The paper's cube beam with the linear law (the reference values are linear)."""
    body = of.Body.box_([0, 0, 0], [1, 1, 1], max_level=level, root=([0, 0, 0], 1.0))
    kw.setdefault("law", "linear")
    sim = of.Simulation(body, of.Material(young=1e5, poisson=0.3, density=1000.0), **kw)
    sim.fix_box([-1, -1, -1], [0, 2, 2])
    return sim


@pytest.fixture
def sphere_mesh():
    from octoflex.shapes import icosphere

    return icosphere(4, radius=0.4, center=(0.51, 0.49, 0.5))
