"""octoflex.allocator: the mmap threshold fixed at import, the freed memory handed back."""

import platform
import sys

import pytest

from octoflex import allocator

glibc = sys.platform.startswith("linux") and platform.libc_ver()[0] == "glibc"


@pytest.mark.skipif(not glibc, reason="glibc only (a no-op elsewhere)")
def test_the_threshold_is_fixed_unless_the_user_chose_one(monkeypatch):
    monkeypatch.delenv("MALLOC_MMAP_THRESHOLD_", raising=False)
    assert allocator.fix_mmap_threshold() is True
    monkeypatch.setenv("MALLOC_MMAP_THRESHOLD_", "131072")
    assert allocator.fix_mmap_threshold() is False
    assert allocator.release_freed_memory() is True


def test_other_c_libraries_get_nothing(monkeypatch):
    monkeypatch.setattr(allocator, "_glibc", lambda: None)
    assert allocator.fix_mmap_threshold() is False
    assert allocator.release_freed_memory() is False
