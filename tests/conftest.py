import os
from pathlib import Path

import numpy as np
import pytest

import octoflex as of

ROOT = Path(__file__).resolve().parent.parent
# The repository's data files (data/PROVENANCE.md): present in every checkout, so a test
# that needs one fails when it is missing instead of skipping.
DATA = ROOT / "data"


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


@pytest.fixture
def sphere_mesh():
    from octoflex.shapes import icosphere

    return icosphere(4, radius=0.4, center=(0.51, 0.49, 0.5))
