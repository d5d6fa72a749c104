"""Shared by the fuzz targets: what counts as a finding.

An input is handled when octoflex answers it with a result or with one of its own
exceptions (``octoflex.OctoflexError``) other than ``InternalError`` (a caught Rust
panic, i.e. a bug). Anything else -- another exception type, a crash, a hang, a NaN in
a result -- is a finding, and atheris stops with the input saved under
``fuzz/artifacts/``."""

from __future__ import annotations

import numpy as np

import octoflex as of


class Finding(Exception):
    pass


def call(fn, *args, **kwargs):
    try:
        return fn(*args, **kwargs)
    except of.InternalError as e:
        raise Finding(f"internal error (Rust panic): {e}") from e
    except of.OctoflexError:
        return None


def check_body(body) -> None:
    """Invariants of any body octoflex returns."""
    L = body.max_level
    fill = body.fill(L)
    if not (np.isfinite(fill).all() and (fill > 0).all() and (fill <= 1).all()):
        raise Finding(f"fill ratios outside (0, 1]: {fill.min()} {fill.max()}")
    if not np.isfinite(body.node_positions()).all():
        raise Finding("non-finite node positions")
    v = body.fill_volume(L)
    if not (np.isfinite(v) and v > 0):
        raise Finding(f"fill volume {v}")
