"""glibc's allocator in this interpreter: a fixed mmap threshold, and handing freed memory back.

glibc serves a block from ``M_MMAP_THRESHOLD`` up by its own mapping, returned to the
system when freed, and smaller ones from its arenas (one per thread, up to eight per core),
whose freed space stays resident until a trim. The threshold starts at 128 KiB and rises to
the size of each larger mapped block freed, up to 32 MiB: after the set-up of a large body
(its coarse levels are tens of MiB) every vector a step allocates comes from the arenas of
the solver's threads, and the resident set drifts a hundred MiB above the memory in use
(``docs/bench/bench-memory.md``, the liver at Nmax 7). Fixed at 4 MiB, the threshold no
longer moves: the vectors of a large body (from about 175 000 nodes) are mapped and
unmapped, smaller ones stay in the arenas as before. Nothing happens on other C libraries
(macOS, musl, Windows).
"""

from __future__ import annotations

import functools
import os

#: ``M_MMAP_THRESHOLD`` of glibc's ``mallopt`` (malloc.h).
_M_MMAP_THRESHOLD = -3
#: The fixed threshold, bytes.
MMAP_THRESHOLD = 4 << 20


def fix_mmap_threshold() -> bool:
    """Fixes glibc's mmap threshold at :data:`MMAP_THRESHOLD` (see the module docs), unless
    the user chose one with ``MALLOC_MMAP_THRESHOLD_``. Called when octoflex is imported;
    True where it was set."""
    libc = _glibc()
    if libc is None or "MALLOC_MMAP_THRESHOLD_" in os.environ:
        return False
    return bool(libc.mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD))


def release_freed_memory() -> bool:
    """Hands the heap memory this process has freed back to the operating system (glibc's
    ``malloc_trim(0)``); False where the C library has no such call.

    Why: every browser that connects to the viewer gets the scene replayed and then every
    frame, each serialised for it alone (with 20 clients at Nmax 5, about 17 MiB a second
    of short-lived buffers), spread over the arenas glibc gives the threads. When the
    clients leave, that memory is free but glibc keeps it in the arenas: the resident set
    stays tens of MiB above the memory in use (``mallinfo2``). Trimming after the clients
    left gives it back, so that the resident set follows the memory in use."""
    libc = _glibc()
    if libc is None:
        return False
    libc.malloc_trim(0)
    return True


@functools.lru_cache(maxsize=1)
def _glibc():
    """glibc with ``mallopt`` and ``malloc_trim`` typed (None elsewhere), looked up once:
    ``platform.libc_ver`` reads the interpreter's binary."""
    import ctypes
    import platform
    import sys

    if not sys.platform.startswith("linux") or platform.libc_ver()[0] != "glibc":
        return None
    try:
        libc = ctypes.CDLL("libc.so.6")
        libc.malloc_trim.argtypes, libc.malloc_trim.restype = [ctypes.c_size_t], ctypes.c_int
        libc.mallopt.argtypes, libc.mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    except (OSError, AttributeError):
        return None
    return libc
