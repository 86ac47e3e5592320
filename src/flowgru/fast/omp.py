"""How long idle OpenMP workers spin (no torch import here: it must run before torch loads).

PyTorch's CPU wheels use GNU OpenMP (libgomp). An idle worker spins for ``GOMP_SPINCOUNT``
iterations between parallel regions, then sleeps; unset, that is 300,000 (``OMP_WAIT_POLICY=
ACTIVE``: for ever, ``PASSIVE``: 0). Both ends cost on the 2-core machines of
docs/performance.md:

* long spinning: when the cores are shared (another process, or the streaming pipeline's own
  flow and writer threads) a spinning worker takes the core the thread it waits for needs; the
  network ran 3-5× slower with 2 threads than with 1 while another job shared the cores;
* no spinning (``PASSIVE``): every one of a step's few hundred parallel regions wakes a
  sleeping worker; the bundled model's step took 113 ms with 1 thread and 152 ms with 2.

A bounded spin of 10,000 iterations keeps the workers awake across the back-to-back regions
of a step (60-78 ms with 2 threads in the same comparison) and lets them sleep soon when a
wait is long; with two CPU-bound processes beside it, it was no slower than ``PASSIVE``.
``flowgru predict``, ``bench`` and ``train`` set it unless ``GOMP_SPINCOUNT`` or
``OMP_WAIT_POLICY`` is set (``OMP_WAIT_POLICY=ACTIVE`` on a dedicated machine).
"""

from __future__ import annotations

import os
import sys

SPIN_COUNT = 10_000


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
