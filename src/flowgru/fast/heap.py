"""Keeping freed memory in the process: no page faults for a step's temporaries (glibc).

Every op of a step allocates its output, and a full-resolution map is megabytes. glibc's
``malloc`` serves a block above its mmap threshold (128 KiB at first, raised dynamically up to
32 MiB as such blocks are freed) with a fresh ``mmap``, and gives the top of its heap back to
the system once more than the trim threshold of it is free. Either way the next step's block
is new memory, and each of its 4 KiB pages faults on first touch (the kernel zeroes it). The
full model's step at 960×320 took 0-3,610 page faults here, depending on the process (0 with
the setting below); in one process, alternating frames with every large block mmapped (33,000
faults a step) and with none (docs/performance_history.md, run L), the step ran 1.26× slower:
~2.4 µs a fault, so the default's faults cost up to ~9 ms of a ~140 ms step.

:func:`keep_freed_memory` serves blocks up to 1 GiB from the heap and never trims it, so a
step reuses the blocks of the step before. The process then keeps its peak heap (a streaming
run's memory stays flat: it is the same peak every step). ``flowgru predict``, ``bench``,
``train`` and ``demo`` call it at start; a library user can call it too.
Nothing happens on other C libraries, where ``MALLOC_MMAP_THRESHOLD_`` /
``MALLOC_TRIM_THRESHOLD_`` are set (glibc's own environment settings win), or with
``FLOWGRU_KEEP_FREED_MEMORY=0``.
"""

from __future__ import annotations

import ctypes
import os
import platform
import sys

# mallopt() parameters of glibc's <malloc.h>
M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3

MMAP_THRESHOLD = 1 << 30  # blocks up to 1 GiB from the heap
MMAP_THRESHOLD_FALLBACK = 32 << 20  # the largest value older glibc versions accept
TRIM_THRESHOLD = (1 << 31) - 1  # in effect never trim (mallopt takes an int)

_kept: bool | None = None  # the outcome of the first call


def _glibc() -> ctypes.CDLL | None:
    if not sys.platform.startswith("linux") or platform.libc_ver()[0] != "glibc":
        return None
    try:
        return ctypes.CDLL("libc.so.6")
    except OSError:
        return None


def keep_freed_memory() -> bool:
    """Make glibc keep freed memory for reuse (module docstring). Returns True where the
    setting is in effect (also on later calls), False where nothing was changed."""
    global _kept
    if _kept is not None:
        return _kept
    env = os.environ
    declined = env.get("FLOWGRU_KEEP_FREED_MEMORY", "1").strip() == "0"
    glibc_set = "MALLOC_MMAP_THRESHOLD_" in env or "MALLOC_TRIM_THRESHOLD_" in env
    libc = None if declined or glibc_set else _glibc()
    if libc is None:
        _kept = False
        return _kept
    mallopt = libc.mallopt
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    mapped = mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD) or mallopt(
        M_MMAP_THRESHOLD, MMAP_THRESHOLD_FALLBACK
    )
    _kept = bool(mapped) and bool(mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD))
    return _kept
