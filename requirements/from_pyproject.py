"""Prints requirement lines of pyproject.toml, one a line, for pip's -r (with -c lock.txt).

    python requirements/from_pyproject.py build runtime [EXTRA ...]

``build`` is [build-system] requires (maturin), ``runtime`` is [project] dependencies,
``all-extras`` every [project.optional-dependencies] extra, any other name that one extra. pyproject.toml stays the one list of what
octoflex needs; requirements/lock.txt only fixes the versions.
"""

import sys
import tomllib
from pathlib import Path

PYPROJECT = Path(__file__).resolve().parent.parent / "pyproject.toml"


def requirements(groups: list[str]) -> list[str]:
    data = tomllib.loads(PYPROJECT.read_text())
    extras = data["project"].get("optional-dependencies", {})
    out: list[str] = []
    for g in groups:
        if g == "build":
            out += data["build-system"]["requires"]
        elif g == "runtime":
            out += data["project"]["dependencies"]
        elif g == "all-extras":
            out += [r for reqs in extras.values() for r in reqs]
        elif g in extras:
            out += extras[g]
        else:
            sys.exit(f"from_pyproject.py: no group {g!r}: use build, runtime, all-extras or an extra of pyproject.toml ({', '.join(extras)})")
    return list(dict.fromkeys(out))


if __name__ == "__main__":
    print("\n".join(requirements(sys.argv[1:])))
