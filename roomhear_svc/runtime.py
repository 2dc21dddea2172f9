"""How roomhear uses the machine: the allocator setting every process applies when it starts (``roomhear`` and the
benches). docs/performance.md has its measurement."""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

M_TRIM_THRESHOLD = -1  # glibc's mallopt parameters (malloc.h)
M_MMAP_THRESHOLD = -3
KEEP_BLOCKS_UP_TO = 32 << 20  # glibc's largest allowed mmap threshold on 64-bit


def keep_freed_buffers() -> bool:
    """Let glibc reuse freed large buffers instead of handing them back to the kernel.

    A measurement's buffers (the recording, its spectrum: a few MB each) are freed
    and allocated again at every sweep. By default glibc maps each one afresh and
    the kernel zero-fills every page at its first touch, at every sweep. Kept in the
    heap, they are reused (the process keeps its peak heap, tens of MB). Returns
    whether it applied: only glibc has these knobs; elsewhere nothing changes.
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        mallopt = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").mallopt
    except (OSError, AttributeError):  # not glibc (musl has no mallopt)
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return bool(mallopt(M_MMAP_THRESHOLD, KEEP_BLOCKS_UP_TO)) and bool(mallopt(M_TRIM_THRESHOLD, 2 * KEEP_BLOCKS_UP_TO))
