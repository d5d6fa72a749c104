"""Optional dependencies (pyproject.toml's extras), imported only where a feature needs them.

A missing one is an :class:`OctoflexError` that names the package to install, with the version
range of octoflex's extra, instead of a bare ``ModuleNotFoundError`` from deep inside a run.
"""

from __future__ import annotations

import importlib
import re
from importlib import metadata

from .errors import OctoflexError

# Version ranges of the extras, for installs whose metadata cannot be read.
_FALLBACK = {"viser": "viser>=1.1,<2", "imageio": "imageio>=2.30", "imageio-ffmpeg": "imageio-ffmpeg>=0.4"}


def _requirement(package: str, extra: str) -> str:
    """``package``'s requirement in octoflex's ``extra`` (e.g. ``viser<2,>=1.1``)."""
    try:
        for line in metadata.requires("octoflex") or []:
            spec, _, marker = line.partition(";")
            name = re.match(r"\s*([A-Za-z0-9._-]+)", spec)
            in_extra = re.search(rf"""extra\s*==\s*['"]{re.escape(extra)}['"]""", marker)
            if name and in_extra and name.group(1).lower() == package.lower():
                return spec.strip().replace(" ", "")
    except metadata.PackageNotFoundError:
        pass
    return _FALLBACK.get(package, package)


def require(module: str, extra: str, feature: str, package: str | None = None):
    """Imports and returns ``module``, or raises :class:`OctoflexError` saying that
    ``feature`` needs ``package`` (default: the module's top-level name) from octoflex's
    ``extra``, and how to install it."""
    try:
        return importlib.import_module(module)
    except ImportError:
        package = package or module.split(".")[0]
        req = _requirement(package, extra)
        raise OctoflexError(
            f"{feature} needs the Python package {package}, which is not installed: "
            f"pip install '{req}' (it is octoflex's '{extra}' extra: pip install 'octoflex[{extra}]'; "
            f"in a checkout, make test installs every extra at the locked versions)"
        ) from None
