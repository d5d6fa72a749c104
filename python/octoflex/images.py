"""Label images in: NIfTI (``.nii``, ``.nii.gz``) through nibabel, NRRD (``.nrrd``, ``.nhdr``)
through pynrrd; the labels' surface by marching cubes (scikit-image) with volume-keeping
Taubin smoothing. :meth:`octoflex.Body.from_labels` builds the body; ``octoflex.load_body``
reads the files.

Why these readers: nibabel and pynrrd are the reference Python readers of their formats
(nibabel resolves NIfTI's sform / qform choice and units, pynrrd reads detached ``.nhdr``
headers and every NRRD encoding), both small and pure Python over numpy. SimpleITK reads
both too but is a large binary wheel and reorients to its own LPS convention.

Conventions: world coordinates are those of the image's affine, in metres, RAS (NIfTI's;
NRRD images in LPS are turned to RAS so that the same scan gives the same body in either
format). Lengths: NIfTI's ``xyzt_units`` (millimetres when unset), NRRD's ``space units``
(millimetres when absent).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .errors import InputError, OctoflexError

IMAGE_SUFFIXES = (".nii", ".nii.gz", ".nrrd", ".nhdr")

# Metres per unit.
_NIFTI_UNITS = {"meter": 1.0, "mm": 1e-3, "micron": 1e-6, "unknown": 1e-3}
_NRRD_UNITS = {"m": 1.0, "meter": 1.0, "meters": 1.0, "cm": 1e-2, "mm": 1e-3, "millimeter": 1e-3, "millimeters": 1e-3,
               "um": 1e-6, "µm": 1e-6, "micron": 1e-6, "microns": 1e-6}


def is_image(path) -> bool:
    """Whether ``path`` names a label image octoflex reads (by its suffix)."""
    return str(path).lower().endswith(IMAGE_SUFFIXES)


def _need(module: str, package: str):
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise InputError(f"reading label images needs {package}, which is not installed: pip install 'octoflex[images]' "
                         f"(nibabel, pynrrd, scikit-image)") from None


def read_labels(path: str | os.PathLike):
    """Reads a label image: returns ``(labels, affine)`` with ``labels`` the stored array (any
    dimension and dtype, checked by :func:`prepare_labels`) and ``affine`` float64 (4, 4) in
    metres, RAS. Raises ``InputError`` for a missing, unreadable or truncated file."""
    p = Path(path)
    if not p.exists():
        raise InputError(f"image file {str(p)!r} does not exist: check the path (relative paths are from the current directory or the scene file)")
    name = p.name.lower()
    if name.endswith((".nii", ".nii.gz")):
        return _read_nifti(p)
    if name.endswith((".nrrd", ".nhdr")):
        return _read_nrrd(p)
    raise InputError(f"{str(p)!r} is not a label image octoflex reads: use NIfTI (.nii, .nii.gz) or NRRD (.nrrd, .nhdr)")


def _read_nifti(p: Path):
    nib = _need("nibabel", "nibabel")
    try:
        img = nib.load(str(p))
        data = np.asanyarray(img.dataobj)
        affine = np.array(img.affine, dtype=np.float64)
        unit = img.header.get_xyzt_units()[0]
    except Exception as e:  # nibabel, gzip and zlib raise many types for broken files
        raise InputError(f"could not read {str(p)!r} as a NIfTI image ({type(e).__name__}: {e}): the file is truncated or not NIfTI; "
                         f"re-export it (.nii or .nii.gz)") from None
    if unit not in _NIFTI_UNITS:
        raise InputError(f"{str(p)!r} gives its lengths in {unit!r}, not a length unit: fix xyzt_units in the header (e.g. mm)")
    affine[:3, :] *= _NIFTI_UNITS[unit]
    return data, affine


def _read_nrrd(p: Path):
    nrrd = _need("nrrd", "pynrrd")
    try:
        data, header = nrrd.read(str(p))
    except Exception as e:  # pynrrd raises NRRDError, ValueError, OSError, zlib errors...
        raise InputError(f"could not read {str(p)!r} as a NRRD image ({type(e).__name__}: {e}): the file (or its detached data file) "
                         f"is truncated or not NRRD; re-export it") from None
    dim = data.ndim
    if "space directions" in header and header["space directions"] is not None:
        dirs = np.array(header["space directions"], dtype=np.float64)
        spatial = [a for a in range(dirs.shape[0]) if np.all(np.isfinite(dirs[a]))] if dirs.ndim == 2 else []
        if dirs.ndim != 2 or dirs.shape[1] != 3 or len(spatial) != dirs.shape[0]:
            # Non-spatial axes (a vector or time axis) have 'none' directions: not a 3-D label map.
            raise InputError(f"{str(p)!r} has {dirs.shape[0]} axes of which {len(spatial)} are spatial (space directions {header['space directions']!r}): "
                             f"octoflex needs a 3-D label image; extract one volume")
        m = dirs.T
        origin = np.array(header.get("space origin", np.zeros(3)), dtype=np.float64).reshape(-1)
    else:
        spacings = np.array(header.get("spacings", np.ones(dim)), dtype=np.float64).reshape(-1)
        if dim == 3 and (not np.all(np.isfinite(spacings)) or np.any(spacings <= 0)):
            raise InputError(f"{str(p)!r} has spacings {spacings.tolist()}: every spacing must be finite and > 0; fix the header "
                             f"(a flip belongs in 'space directions')")
        m = np.diag(spacings[:3]) if dim == 3 else np.eye(3)
        origin = np.zeros(3)
    if origin.size != 3:
        raise InputError(f"{str(p)!r} has a space origin of {origin.size} components, expected 3: fix the header")
    units = header.get("space units")
    scale = 1e-3
    if units is not None:
        units = [str(u).strip().lower() for u in units]
        bad = [u for u in units if u not in _NRRD_UNITS]
        if bad or len(set(units)) != 1:
            raise InputError(f"{str(p)!r} has space units {units!r}: octoflex needs one length unit for all axes (m, cm, mm, um)")
        scale = _NRRD_UNITS[units[0]]
    affine = np.eye(4)
    affine[:3, :3] = m * scale
    affine[:3, 3] = origin * scale
    space = str(header.get("space", "")).lower()
    # NRRD's LPS (DICOM) and LAS to NIfTI's RAS: negate the flipped world axes.
    flip = {"left-posterior-superior": [0, 1], "lps": [0, 1], "left-anterior-superior": [0], "las": [0]}.get(space, [])
    affine[flip, :] *= -1.0
    return data, affine


def _axis_map(affine: np.ndarray, shape):
    """For an axis-aligned affine: per world axis ``c``, the image axis, its sign and spacing."""
    a = np.asarray(affine, dtype=np.float64)
    if a.shape != (4, 4):
        raise InputError(f"affine must be a (4, 4) matrix (voxel indices to metres), got shape {list(a.shape)}")
    if not np.all(np.isfinite(a)):
        raise InputError(f"the affine has non-finite entries (NaN or inf spacing or origin): {a[:3].tolist()}; fix the image header (pixdim / space directions)")
    m = a[:3, :3]
    spacing = np.linalg.norm(m, axis=0)
    for j in range(3):
        if not spacing[j] > 0:
            raise InputError(f"the voxel spacing along image axis {j} is zero (affine column {m[:, j].tolist()}): fix the image header (pixdim / space directions)")
    world = np.argmax(np.abs(m), axis=0)
    cosines = np.abs(m[world, range(3)]) / spacing
    if len(set(world.tolist())) != 3 or np.any(cosines < 1 - 1e-6):
        angle = float(np.degrees(np.arccos(np.clip(cosines.min(), -1, 1))))
        raise InputError(f"the image is oblique: its axes are turned {angle:.2f} degrees from the world axes (affine {m.tolist()}); "
                         f"resample it onto an axis-aligned grid first (e.g. nibabel.processing.resample_to_output, or SimpleITK's Resample)")
    perm = [int(np.where(world == c)[0][0]) for c in range(3)]  # image axis along world axis c
    sign = [float(np.sign(m[c, perm[c]])) for c in range(3)]
    step = [float(abs(m[c, perm[c]])) for c in range(3)]
    origin = [float(a[c, 3] + (m[c, perm[c]] * (shape[perm[c]] - 1) if sign[c] < 0 else 0.0)) for c in range(3)]
    return perm, sign, step, origin


def prepare_labels(labels, affine, select=None, threshold=None):
    """Checks a label image and brings it to the core's form: returns ``(index, origin,
    spacing, values)`` with ``index`` uint16 (nx, ny, nz) along the world axes (0 = not
    selected, ``i`` = ``values[i - 1]``), ``origin`` the centre of voxel (0, 0, 0) and
    ``spacing`` the voxel size (m). Raises ``InputError`` naming the problem."""
    _need("skimage.measure", "scikit-image")  # for the surface: fail before anything is built
    try:
        a = np.asanyarray(labels)
    except Exception as e:
        raise InputError(f"labels must be a 3-D integer array ({type(e).__name__}: {e})") from None
    if a.dtype == bool:
        a = a.astype(np.uint8)
    if a.dtype.kind not in "iuf":
        raise InputError(f"labels must be integers, got dtype {a.dtype}: pass an integer array of shape (nx, ny, nz)")
    while a.ndim > 3 and a.shape[-1] == 1:  # NIfTI's (x, y, z, 1)
        a = a[..., 0]
    if a.ndim != 3:
        what = {0: "a single value", 1: "1-D", 2: "2-D (one slice)"}.get(a.ndim, f"{a.ndim}-D")
        raise InputError(f"the label image is {what}, shape {list(a.shape)}: octoflex needs a 3-D label image (nx, ny, nz)"
                         + ("; pick one volume, e.g. data[..., 0]" if a.ndim > 3 else "; stack the slices into a volume"))
    if min(a.shape) == 0:
        raise InputError(f"the label image is empty, shape {list(a.shape)}: it needs at least one voxel per axis")
    perm, sign, spacing, origin = _axis_map(affine, a.shape)
    if threshold is not None:
        t = float(threshold)
        if not np.isfinite(t):
            raise InputError(f"threshold must be a finite number, got {threshold!r}")
        a = (a >= t).astype(np.uint8)
        if select is not None and list(np.atleast_1d(select)) != [1]:
            raise InputError("with threshold, the body is the voxels >= threshold (label 1): leave select out")
    elif a.dtype.kind == "f":
        finite = np.isfinite(a)
        bad = a[~finite | (a != np.round(np.where(finite, a, 0)))]
        if bad.size:
            raise InputError(f"the image holds non-integer values (e.g. {float(bad.flat[0])!r}): it looks like an intensity image, "
                             f"not a label map; pass threshold=... to segment it (voxels >= threshold), or store the labels as integers")
        a = a.astype(np.int64)
    lo, hi = int(a.min()), int(a.max())
    if hi - lo < (1 << 24):
        counts = np.bincount((a - lo).ravel().astype(np.int64), minlength=hi - lo + 1)
        present = (np.nonzero(counts)[0] + lo).tolist()
    else:
        present = np.unique(a).tolist()
    nonzero = [v for v in present if v != 0]
    if select is None:
        values = nonzero
        if not values:
            raise InputError("the label image has no non-zero label (every voxel is background): pass an image with labelled voxels")
    else:
        try:
            values = [int(v) for v in np.atleast_1d(np.asarray(select))]
        except (TypeError, ValueError):
            raise InputError(f"select must be a list of integer labels, got {select!r}") from None
        if not values:
            raise InputError("select is empty: name at least one label (e.g. select=[5])")
        if len(set(values)) != len(values):
            raise InputError(f"select names a label twice: {values}")
        if 0 in values:
            raise InputError("label 0 is the background: select the labels of the structures")
        absent = [v for v in values if v not in set(present)]
        if absent:
            shown = ", ".join(map(str, nonzero[:50])) + (", ..." if len(nonzero) > 50 else "")
            raise InputError(f"label {absent[0]} is not in the image{' (nor ' + ', '.join(map(str, absent[1:])) + ')' if len(absent) > 1 else ''}: "
                             f"it holds the labels {shown} ({len(nonzero)} non-zero); select labels that are present")
    if len(values) >= 65535:
        raise InputError(f"too many labels selected ({len(values)}): at most 65534")
    if hi - lo < (1 << 24):
        lut = np.zeros(hi - lo + 1, dtype=np.uint16)
        lut[np.asarray(values) - lo] = np.arange(1, len(values) + 1, dtype=np.uint16)
        index = lut[a - lo]
    else:
        order = np.argsort(values)
        sv = np.asarray(values)[order]
        pos = np.clip(np.searchsorted(sv, a), 0, len(sv) - 1)
        index = np.where(sv[pos] == a, order[pos] + 1, 0).astype(np.uint16)
    index = np.transpose(index, perm)
    flips = tuple(c for c in range(3) if sign[c] < 0)
    if flips:
        index = np.flip(index, axis=flips)
    return np.ascontiguousarray(index, dtype=np.uint16), origin, spacing, values


def _signed_volume(v: np.ndarray, f: np.ndarray) -> float:
    c = v.mean(axis=0)
    a, b, d = v[f[:, 0]] - c, v[f[:, 1]] - c, v[f[:, 2]] - c
    return float(np.einsum("ij,ij->i", a, np.cross(b, d)).sum() / 6.0)


def volume_centroid(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Centroid of the solid a closed surface encloses (tetrahedra from its vertex mean)."""
    c = v.mean(axis=0)
    a, b, d = v[f[:, 0]] - c, v[f[:, 1]] - c, v[f[:, 2]] - c
    w = np.einsum("ij,ij->i", a, np.cross(b, d))
    return c + ((a + b + d) / 4.0 * w[:, None]).sum(axis=0) / w.sum()


def taubin(vertices: np.ndarray, triangles: np.ndarray, iterations: int = 10, lamb: float = 0.5, mu: float = -0.52) -> np.ndarray:
    """Taubin's smoothing (a shrinking step ``λ`` and an inflating step ``μ`` of the umbrella
    Laplacian, ``iterations`` pairs): removes the voxel staircase with little shrinkage.
    ``1/λ + 1/μ ≈ 0.08`` keeps the low frequencies. Returns the new float64 (n, 3) vertices."""
    v = np.array(vertices, dtype=np.float64)
    n = len(v)
    e = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]]).astype(np.int64)
    key = np.unique(np.minimum(e[:, 0], e[:, 1]) * n + np.maximum(e[:, 0], e[:, 1]))
    i, j = key // n, key % n
    deg = np.bincount(np.concatenate([i, j]), minlength=n).astype(np.float64)
    deg[deg == 0] = 1.0
    both, other = np.concatenate([i, j]), np.concatenate([j, i])
    for _ in range(iterations):
        for k in (lamb, mu):
            mean = np.stack([np.bincount(both, weights=v[other, c], minlength=n) for c in range(3)], axis=1) / deg[:, None]
            v += k * (mean - v)
    return v


def _shell(mask: np.ndarray, origin, spacing, smoothing: int):
    measure = _need("skimage.measure", "scikit-image")
    idx = np.argwhere(mask)
    lo, hi = idx.min(axis=0), idx.max(axis=0) + 1
    crop = np.zeros(tuple(hi - lo + 2), dtype=np.float32)
    crop[1:-1, 1:-1, 1:-1] = mask[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]
    # Level ½ of the padded mask: the surface runs through the voxel faces (at the border too).
    v, f, _, _ = measure.marching_cubes(crop, level=0.5, spacing=tuple(spacing), allow_degenerate=False)
    v = v + (np.asarray(lo, float) - 1.0) * spacing + origin
    f = f.astype(np.int64)
    if _signed_volume(v, f) < 0:
        f = f[:, [0, 2, 1]]
    if smoothing > 0:
        v = taubin(v, f, smoothing)
    # Keep the voxels' volume: rescale about the centroid.
    target = float(mask.sum()) * float(np.prod(spacing))
    vol = _signed_volume(v, f)
    if vol > 0:
        c = volume_centroid(v, f)
        v = c + (v - c) * (target / vol) ** (1.0 / 3.0)
    return v, f


def label_surface(index, origin, spacing, per_label: bool = False, smoothing: int = 10):
    """The surface of the selected voxels for rendering and embedding: marching cubes at the
    voxel faces, ``smoothing`` Taubin pairs, then rescaled about its centroid to enclose the
    voxels' volume exactly. ``per_label``: one closed shell per label (shared faces appear in
    both) instead of one around their union. Returns ``(vertices float64 (n, 3), triangles
    int64 (m, 3))``."""
    index = np.asarray(index)
    origin = np.asarray(origin, dtype=np.float64)
    spacing = np.asarray(spacing, dtype=np.float64)
    masks = [index == i for i in range(1, int(index.max()) + 1)] if per_label else [index > 0]
    verts, tris, base = [], [], 0
    for m in masks:
        if not m.any():
            continue
        v, f = _shell(m, origin, spacing, int(smoothing))
        verts.append(v)
        tris.append(f + base)
        base += len(v)
    if not verts:
        raise OctoflexError("no selected voxel to make a surface of")
    return np.ascontiguousarray(np.concatenate(verts)), np.ascontiguousarray(np.concatenate(tris))


def load_labels(path, labels=None, max_level: int = 5, **kwargs):
    """Reads a label image and builds a :class:`octoflex.Body` of the selected ``labels``
    (default: every non-zero label). Extra keyword arguments go to ``Body.from_labels``."""
    from . import Body

    data, affine = read_labels(path)
    return Body.from_labels(data, affine, select=labels, max_level=max_level, **kwargs)
