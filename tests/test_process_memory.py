"""Freed memory kept for reuse (flowgru.process): the blocks of one step serve the next."""

import os
import platform
import subprocess
import sys

import pytest

glibc = pytest.mark.skipif(
    not sys.platform.startswith("linux") or platform.libc_ver()[0] != "glibc",
    reason="mallopt is glibc's",
)

# allocate and touch 24 MiB blocks, like a step's full-resolution maps, and count the page
# faults of the last 8 rounds (the first ones may grow the heap)
_FAULTS = """
import resource, sys
import torch
from flowgru.process import keep_freed_memory
kept = keep_freed_memory() if sys.argv[1] == "keep" else False
def rounds(n):
    for _ in range(n):
        a = torch.ones(6 << 20); b = a * 2; del a, b
rounds(8)
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
rounds(8)
print(kept, resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def _faults(mode: str, **env) -> tuple[bool, int]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")} | env
    out = subprocess.run(
        [sys.executable, "-c", _FAULTS, mode], env=env, capture_output=True, text=True, check=True
    ).stdout.split()
    return out[0] == "True", int(out[1])


@glibc
def test_kept_memory_serves_the_next_blocks_without_page_faults():
    kept, faults = _faults("keep")
    _, default = _faults("default", MALLOC_MMAP_THRESHOLD_="131072")  # every block mmapped
    assert kept
    block = (24 << 20) // 4096  # the pages of one block
    pages = 8 * 2 * block  # what the 16 blocks would fault if all were new
    assert default > pages // 2  # the reference really faults
    # the heap may still grow by a block once (about 1 run in 4 on glibc 2.36: where the
    # allocator's own small blocks land differs from run to run); never by more than two
    assert faults <= 2 * block


@glibc
@pytest.mark.parametrize(
    "env", [{"MALLOC_TRIM_THRESHOLD_": "131072"}, {"FLOWGRU_KEEP_FREED_MEMORY": "0"}]
)
def test_a_users_setting_wins(env):
    kept, _ = _faults("keep", **env)
    assert not kept
