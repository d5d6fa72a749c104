"""`octoflex show-levels`: the pictures of Figures 1 and 4 (octree, mechanical, geometric
leaves, leaf density) and the mechanical leaves from the adaptive model."""

import numpy as np
import pytest

import octoflex as of
from octoflex.cli import main
from octoflex.levels_figures import PLACEHOLDER_LABEL, mechanical_leaves_for, write_level_pictures

NAMES = ["octree_leaves.png", "mechanical_leaves.png", "geometric_leaves.png", "mechanical_density.png"]


@pytest.fixture
def figure_texts(monkeypatch):
    """{PNG name: every title and text of the figure saved there}: what the pictures say,
    read from the figures as they are saved (a PNG holds no text to search)."""
    pytest.importorskip("matplotlib")
    from matplotlib.figure import Figure

    seen: dict[str, str] = {}
    save = Figure.savefig

    def savefig(self, fname, *args, **kwargs):
        texts = [t.get_text() for t in self.texts]
        if self._suptitle is not None:
            texts.append(self._suptitle.get_text())
        texts += [ax.get_title() for ax in self.axes]
        seen[str(fname).rsplit("/", 1)[-1]] = "\n".join(texts)
        return save(self, fname, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", savefig)
    return seen


def test_show_levels_default_body_writes_the_pngs(tmp_path, capsys, figure_texts):
    assert main(["show-levels", "--out", str(tmp_path), "--max-level", "4"]) == 0
    out = capsys.readouterr().out
    for n in NAMES:
        p = tmp_path / n
        assert p.exists() and p.stat().st_size > 10_000, n
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert n in out
    # No leaves supplied: the mechanical pictures show the reference pull's adaptive leaves
    # and say so; the other two do not depend on them.
    assert sorted(figure_texts) == sorted(NAMES)
    for n in NAMES:
        assert (PLACEHOLDER_LABEL in figure_texts[n]) == (n in ("mechanical_leaves.png", "mechanical_density.png")), n


def test_adaptive_mechanical_leaves_tile_the_fine_cells():
    from octoflex.shapes import organ

    v, t = organ(3)
    body = of.Body.from_mesh(v, t, max_level=5)
    levels, lows, sizes = mechanical_leaves_for(body, steps=10)
    assert levels.dtype == np.uint8 and lows.shape == (len(levels), 3) and sizes.shape == (len(levels),)
    assert lows.dtype == np.float64 and sizes.dtype == np.float64
    assert levels.min() < 5 and levels.max() == 5, "the adaptive leaves mix levels"
    # Every active fine cell lies in exactly one leaf (a partition of the fine cells).
    h = body.cell_size(5)
    origin = np.asarray(body.root[0])
    centres = origin + (np.asarray(body.cells(5)) + 0.5) * h
    inside = np.all((centres[:, None, :] >= lows[None]) & (centres[:, None, :] < lows[None] + sizes[None, :, None]), axis=2)
    assert np.all(inside.sum(axis=1) == 1)
    # Deterministic.
    again = mechanical_leaves_for(body, steps=10)
    assert all(np.array_equal(a, b) for a, b in zip(again, (levels, lows, sizes)))


def test_supplied_mechanical_leaves_are_drawn_without_the_placeholder(tmp_path, figure_texts):
    from octoflex.bench.nrend import loaded_simulation
    from octoflex.shapes import organ

    v, t = organ(3)
    sim = loaded_simulation(v, t, 3)
    body = sim.body
    c = np.asarray(body.cells(2))
    mech = (np.full(len(c), 2, np.uint8), np.asarray(body.root[0]) + c * body.cell_size(2), np.full(len(c), body.cell_size(2)))
    paths = write_level_pictures(sim, tmp_path, mechanical=mech, name="level-2 leaves")
    assert [p.name for p in paths] == NAMES and all(p.exists() for p in paths)
    assert not any(PLACEHOLDER_LABEL in t for t in figure_texts.values()), "the placeholder label on supplied leaves"
    # The supplied leaves are the ones drawn: all of level 2, their count in the titles.
    assert f"(b) mechanical leaves: {len(c)} cells" in figure_texts["mechanical_leaves.png"]
    assert f"level-2 leaves; L2: {len(c)}" in figure_texts["mechanical_leaves.png"]
    assert "(d) density of mechanical leaves, level-2 leaves" in figure_texts["mechanical_density.png"]
