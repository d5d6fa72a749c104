"""Benchmarks: scripts that print tables (and write JSON and plots), not timed tests."""

from __future__ import annotations

import os
from pathlib import Path

from octoflex.errors import InputError

# The checkout's data/ folder (python/octoflex/bench/ -> the repository root, see
# data/PROVENANCE.md): the benches run from a checkout (`make build`); a wheel carries no data.
DATA = Path(__file__).resolve().parents[3] / "data"


def liver_path() -> Path:
    """The SOFA liver surface ``liver-smooth.obj`` (centimetres): the file named by
    ``OCTOFLEX_LIVER`` if set, else the checkout's ``data/liver-smooth.obj``. A missing file
    is an :class:`InputError`, never a silently shorter table."""
    env = os.environ.get("OCTOFLEX_LIVER")
    path = Path(env) if env else DATA / "liver-smooth.obj"
    if not path.is_file():
        where = f"OCTOFLEX_LIVER={env} names no file" if env else f"{path} not found"
        raise InputError(f"the liver surface is needed here and {where}: run the benches from an octoflex checkout "
                         "(its data/ folder holds liver-smooth.obj), or set OCTOFLEX_LIVER to that file")
    return path
