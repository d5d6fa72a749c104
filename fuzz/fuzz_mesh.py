"""Coverage-guided fuzzing of mesh ingestion: bytes -> a temporary OBJ / STL / OFF / PLY
file -> ``octoflex.io.read_surface`` -> ``octoflex.Body.from_mesh``; and bytes as raw
vertex and index arrays straight into ``Body.from_mesh``.

    .venv/bin/python fuzz/fuzz_mesh.py -max_total_time=150 fuzz/corpus/mesh

(see ``make fuzz``). Findings are defined in ``fuzz/common.py``."""

import os
import sys
import tempfile

import atheris

with atheris.instrument_imports(include=["octoflex", "meshio"]):
    import meshio  # noqa: F401  (imported here so that its readers are instrumented)
    import numpy as np

    import octoflex as of
    from octoflex.io import read_surface

sys.path.insert(0, os.path.dirname(__file__))
from common import Finding, call, check_body  # noqa: E402

FORMATS = ["obj", "stl", "off", "ply"]
TMP = tempfile.mkdtemp(prefix="octoflex-fuzz-")


def build(v, f, level):
    body = call(of.Body.from_mesh, v, f, max_level=level, memory_limit_gib=0.25)
    if body is not None:
        check_body(body)
        r = body.mesh_report()
        if not (r["enclosed_volume"] > 0 and np.isfinite(r["area"])):
            raise Finding(f"bad mesh report {r}")


def one_input(data: bytes) -> None:
    if len(data) < 2:
        return
    mode, level, payload = data[0], data[1] % 4, data[2:]
    if mode % 2 == 0:
        # A file of one of the formats.
        path = os.path.join(TMP, "mesh." + FORMATS[(mode // 2) % len(FORMATS)])
        with open(path, "wb") as fh:
            fh.write(payload)
        got = call(read_surface, path)
        if got is None:
            return
        v, f = got
        if v.dtype != np.float64 or f.dtype != np.int64 or v.shape[1:] != (3,) or f.shape[1:] != (3,):
            raise Finding(f"read_surface returned {v.dtype} {v.shape}, {f.dtype} {f.shape}")
        build(v, f, level)
    else:
        # Raw arrays: float64 coordinates, then small triangle indices.
        fdp = atheris.FuzzedDataProvider(payload)
        nv = fdp.ConsumeIntInRange(0, 40)
        coords = [fdp.ConsumeRegularFloat() if fdp.ConsumeBool() else float(fdp.ConsumeIntInRange(-3, 3)) for _ in range(3 * nv)]
        nt = fdp.ConsumeIntInRange(0, 60)
        idx = [fdp.ConsumeIntInRange(-1, max(nv, 1)) for _ in range(3 * nt)]
        build(np.array(coords, float).reshape(-1, 3), np.array(idx, np.int64).reshape(-1, 3), level)


if __name__ == "__main__":
    atheris.Setup(sys.argv, one_input)
    atheris.Fuzz()
