"""OpenMP thread waiting on shared CPUs (no torch import here: it must run before torch loads).

By default the OpenMP runtime of PyTorch's CPU wheels (libgomp) lets idle worker threads
spin between parallel regions. When the cores are shared — with another process, or with
the streaming pipeline's own flow and writer threads — a spinning thread takes the core the
thread it waits for needs, and every one of a step's few hundred parallel regions then costs a
scheduler time slice: on the 2-core machines of docs/performance.md the network ran 3-5×
slower with 2 threads than with 1 while another job shared the cores. ``OMP_WAIT_POLICY=
PASSIVE`` makes idle workers sleep instead; ``flowgru predict`` and ``flowgru bench`` set it
unless it is already set (``OMP_WAIT_POLICY=ACTIVE`` restores spinning on a dedicated machine).
"""

from __future__ import annotations

import os
import sys


def prefer_passive_wait() -> str | None:
    """Set ``OMP_WAIT_POLICY=PASSIVE`` unless the variable is set or torch is already
    loaded (then the runtime has read it). Returns the policy in effect (None: default)."""
    if "OMP_WAIT_POLICY" not in os.environ and "torch" not in sys.modules:
        os.environ["OMP_WAIT_POLICY"] = "PASSIVE"
    return os.environ.get("OMP_WAIT_POLICY")
