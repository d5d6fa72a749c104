import os
from pathlib import Path

import numpy as np
import pytest

import octoflex as of

ROOT = Path(__file__).resolve().parent.parent
# The shared data folder beside the checkout (OCTOFLEX_SHARED_DATA overrides it, e.g. for a worktree).
SHARED_DATA = Path(os.environ.get("OCTOFLEX_SHARED_DATA", ROOT.parent / "shared" / "data"))


def shared_mesh(name: str) -> Path:
    p = SHARED_DATA / name
    if not p.exists():
        pytest.skip(f"{p} not present (shared data is optional)")
    return p


def example_seg() -> Path:
    """The example CT segmentation (41 labels; liver 5, gallbladder 4): the repository's copy
    in data/, else the shared data folder's."""
    p = ROOT / "data" / "example_seg.nii.gz"
    return p if p.exists() else shared_mesh("example_seg.nii.gz")


def unit_beam(level: int, **kw) -> of.Simulation:
    body = of.Body.box_([0, 0, 0], [1, 1, 1], max_level=level, root=([0, 0, 0], 1.0))
    sim = of.Simulation(body, of.Material(young=1e5, poisson=0.3, density=1000.0), **kw)
    sim.fix_box([-1, -1, -1], [0, 2, 2])
    return sim


@pytest.fixture
def sphere_mesh():
    from octoflex.shapes import icosphere

    return icosphere(4, radius=0.4, center=(0.51, 0.49, 0.5))
