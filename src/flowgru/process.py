"""The process-wide settings a command or benchmark makes once, first: :func:`setup_process`.

Two settings, each a user's own environment setting overrides:

* **OpenMP spinning** (:func:`bound_openmp_spinning`). PyTorch's CPU wheels use GNU OpenMP
  (libgomp). An idle worker spins for ``GOMP_SPINCOUNT`` iterations between parallel regions,
  then sleeps; unset, that is 300,000 (``OMP_WAIT_POLICY=ACTIVE``: for ever, ``PASSIVE``: 0).
  Long spinning takes the core a shared machine's other threads need (the network ran 3-5×
  slower with 2 threads than with 1 while another job shared the cores); no spinning wakes a
  sleeping worker in each of a step's few hundred parallel regions (113 ms with 1 thread, 152
  ms with 2). A bounded spin of 10,000 iterations keeps the workers awake across a step's
  back-to-back regions (60-78 ms with 2 threads) and lets them sleep soon when a wait is long.
  The runtime reads the setting when torch loads: it must be made before, so this module
  imports nothing that loads torch (``flowgru.fast`` does).
* **Freed memory kept** (:func:`keep_freed_memory`, glibc). Every op of a step allocates its
  output, and a full-resolution map is megabytes. glibc serves a block above its mmap
  threshold with a fresh ``mmap`` and trims the top of its heap once enough of it is free, so
  the next step's blocks are new memory whose pages fault on first touch (the full model's step
  at 960×320 ran 1.26× slower with every large block mmapped). Serving blocks up to 1 GiB from
  the heap and never trimming it lets a step reuse the blocks of the step before; the process
  keeps its peak heap (a streaming run's memory stays flat). Nothing happens on other C
  libraries, where ``MALLOC_MMAP_THRESHOLD_`` / ``MALLOC_TRIM_THRESHOLD_`` are set, or with
  ``FLOWGRU_KEEP_FREED_MEMORY=0``.

``flowgru predict``, ``bench`` and ``train`` and the benchmarks that time the network make both;
``flowgru demo`` and ``benchmarks/bench_memory.py`` keep freed memory only.
"""

from __future__ import annotations

import ctypes
import os
import platform
import sys
from dataclasses import dataclass

SPIN_COUNT = 10_000  # GOMP_SPINCOUNT: iterations an idle OpenMP worker spins before it sleeps

# mallopt() parameters of glibc's <malloc.h>
M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD = 1 << 30  # blocks up to 1 GiB from the heap
MMAP_THRESHOLD_FALLBACK = 32 << 20  # the largest value older glibc versions accept
TRIM_THRESHOLD = (1 << 31) - 1  # in effect never trim (mallopt takes an int)

_kept: bool | None = None  # the outcome of the first keep_freed_memory call


@dataclass(frozen=True)
class ProcessSetup:
    """What :func:`setup_process` found in effect."""

    openmp_spin_count: str | None  # GOMP_SPINCOUNT now (None: OMP_WAIT_POLICY or unset)
    freed_memory_kept: bool  # glibc keeps freed blocks for reuse


def setup_process(*, openmp: bool = True, keep_memory: bool = True) -> ProcessSetup:
    """Make this process's settings (module docstring), first thing in a command or benchmark:
    ``openmp`` bounds OpenMP spinning (before torch loads: afterwards it changes nothing),
    ``keep_memory`` keeps freed memory for reuse. Calling it again changes nothing."""
    if openmp:
        bound_openmp_spinning()
    kept = keep_freed_memory() if keep_memory else bool(_kept)
    return ProcessSetup(os.environ.get("GOMP_SPINCOUNT"), kept)


def bound_openmp_spinning() -> str | None:
    """Set ``GOMP_SPINCOUNT`` to :data:`SPIN_COUNT` unless it or ``OMP_WAIT_POLICY`` is set or
    torch is already loaded (its runtime has then read them). Returns the spin count set by
    the environment, or None where ``OMP_WAIT_POLICY`` decides."""
    env = os.environ
    if "GOMP_SPINCOUNT" not in env and "OMP_WAIT_POLICY" not in env and "torch" not in sys.modules:
        env["GOMP_SPINCOUNT"] = str(SPIN_COUNT)
    return env.get("GOMP_SPINCOUNT")


def workers_yield_soon() -> bool:
    """True when idle OpenMP workers do not hold a core for long: ``OMP_WAIT_POLICY=PASSIVE``
    or a ``GOMP_SPINCOUNT`` of at most 100,000 iterations."""
    if os.environ.get("OMP_WAIT_POLICY", "").upper() == "PASSIVE":
        return True
    count = os.environ.get("GOMP_SPINCOUNT", "").strip()
    return count.isdigit() and int(count) <= 100_000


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
