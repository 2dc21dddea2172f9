"""How roomhear uses the machine: the allocator setting every process applies when it starts (``roomhear`` and the
benches), and the priority of work done ahead of need."""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import os
import sys
import threading
from concurrent.futures import ThreadPoolExecutor

M_TRIM_THRESHOLD = -1  # glibc's mallopt parameters (malloc.h)
M_MMAP_THRESHOLD = -3
KEEP_BLOCKS_UP_TO = 32 << 20  # glibc's largest allowed mmap threshold on 64-bit


def keep_freed_buffers() -> bool:
    """Let glibc reuse freed large buffers instead of handing them back to the kernel.

    A measurement's buffers (the recording, its spectrum: a few MB each) are freed
    and allocated again at every sweep. By default glibc maps each one afresh and
    the kernel zero-fills every page at its first touch: the audio driver took
    ~5,800 page faults a sweep, 10 s of system time in the demo's 720 sweeps, and on
    a shared VM each fault after an idle wait costs more. Kept in the heap, they are
    reused (the process keeps its peak heap, tens of MB). Returns whether it
    applied: only glibc has these knobs; elsewhere nothing changes.
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        mallopt = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").mallopt
    except (OSError, AttributeError):  # not glibc (musl has no mallopt)
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return bool(mallopt(M_MMAP_THRESHOLD, KEEP_BLOCKS_UP_TO)) and bool(mallopt(M_TRIM_THRESHOLD, 2 * KEEP_BLOCKS_UP_TO))


BACKGROUND_NICE = 10  # CFS/EEVDF weight 110 against a normal thread's 1024


def background_executor(name: str) -> ThreadPoolExecutor:
    """One worker thread, below normal priority, for work nobody waits for yet.

    A mission analyses an arm setting's echoes while the next one is acquired; nothing
    waits for the analysis until the stop ends. Over the services the acquisition is a
    chain of hops between processes on the machine's few cores: a hop woken on the CPU
    the analysis holds waited behind it (``bench/hop_trace.py``: the measure request's
    hops averaged 2.6 ms against 1.2 at the median). At a lower priority the analysis
    gives way at once. On Linux a thread has a priority of its own; elsewhere the worker
    runs at normal priority.
    """

    def lower() -> None:
        if sys.platform.startswith("linux"):
            with contextlib.suppress(OSError):
                os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), BACKGROUND_NICE)

    return ThreadPoolExecutor(1, thread_name_prefix=name, initializer=lower)
