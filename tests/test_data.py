"""The repository's data/ folder: every file there, intact, with its provenance and licence;
a missing data file is an error, never a skipped check."""

import hashlib
import subprocess
import sys

import pytest

import octoflex as of
from conftest import DATA, ROOT


def test_data_files_match_their_checksums():
    lines = (DATA / "SHA256SUMS").read_text().split("\n")
    sums = dict(reversed(line.split()) for line in lines if line.strip())
    assert sorted(sums) == ["example_seg.nii.gz", "liver-smooth.obj", "liver.obj"]
    for name, digest in sums.items():
        assert hashlib.sha256((DATA / name).read_bytes()).hexdigest() == digest, name


def test_every_data_file_has_provenance_and_licence():
    provenance = (DATA / "PROVENANCE.md").read_text()
    for name in ("liver-smooth.obj", "liver.obj", "example_seg.nii.gz"):
        assert f"`{name}`" in provenance, name
    # The licences' full texts, not a name alone.
    assert "GNU LESSER GENERAL PUBLIC LICENSE" in (DATA / "LICENSE-LGPL-2.1.txt").read_text()
    assert "Version 2.1" in (DATA / "LICENSE-LGPL-2.1.txt").read_text()
    assert "Apache License" in (DATA / "LICENSE-Apache-2.0.txt").read_text()
    assert "LICENSE-LGPL-2.1.txt" in provenance and "LICENSE-Apache-2.0.txt" in provenance


def test_nothing_reads_a_data_folder_outside_the_repository():
    # The data lived in ../shared/data beside a checkout once; a fresh clone has no such folder.
    tracked = subprocess.run(["git", "-C", str(ROOT), "grep", "-n", "-I", "-e", "shared/data", "-e", '"shared" /'],
                             capture_output=True, text=True)
    if tracked.returncode == 128:
        pytest.fail(f"git grep failed: {tracked.stderr}")
    prose = lambda path: path == "README.md" or path.endswith(".md")  # noqa: E731 (history may name it)
    hits = [line for line in tracked.stdout.splitlines() if not (line.startswith("tests/test_data.py:") or prose(line.split(":")[0]))]
    assert hits == [], "\n".join(hits)


def test_benches_refuse_a_missing_liver(monkeypatch, tmp_path):
    from octoflex.bench import liver_path
    from octoflex.bench.realtime import liver_surface

    assert liver_path() == DATA / "liver-smooth.obj"
    v, t = liver_surface()
    assert v.shape[1] == 3 and t.shape[1] == 3 and 0.04 < float(v.max(0)[0] - v.min(0)[0]) < 0.08  # metres
    monkeypatch.setenv("OCTOFLEX_LIVER", str(tmp_path / "absent.obj"))
    with pytest.raises(of.InputError, match="OCTOFLEX_LIVER=.*absent.obj names no file.*data/"):
        liver_surface()


def test_a_missing_extra_names_what_to_install(monkeypatch):
    from octoflex._optional import require

    assert require("json", "viewer", "x").dumps([]) == "[]"
    with pytest.raises(of.OctoflexError, match=r"the viewer needs the Python package no_such_pkg_x.*octoflex\[viewer\]"):
        require("no_such_pkg_x", "viewer", "the viewer")
    # viser's range comes from the installed metadata (pyproject.toml's viewer extra).
    monkeypatch.setitem(sys.modules, "viser", None)  # makes `import viser` fail
    with pytest.raises(of.OctoflexError, match=r"pip install 'viser<2,>=1\.1'|pip install 'viser>=1\.1,<2'"):
        require("viser", "viewer", "the viewer")
