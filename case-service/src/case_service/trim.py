"""Give freed heap memory back to the OS after a large import (glibc keeps it per thread arena)."""

from __future__ import annotations

import ctypes
import ctypes.util

_libc_name = ctypes.util.find_library("c")
_libc = ctypes.CDLL(_libc_name) if _libc_name else None


def release_memory() -> None:
    """malloc_trim(0) where glibc provides it; a no-op elsewhere."""
    if _libc is not None and hasattr(_libc, "malloc_trim"):
        _libc.malloc_trim(0)
