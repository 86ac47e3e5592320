"""The command-line parsers load without torch: `predict`, `bench` and `train` set
GOMP_SPINCOUNT before torch starts its OpenMP pool (docs/performance.md), and `--help` is fast."""

from __future__ import annotations

import subprocess
import sys

from flowgru.cli import COMMANDS


def test_no_parser_imports_torch():
    code = (
        "import sys, flowgru.cli as c\n"
        f"for name in {sorted(COMMANDS)!r}:\n"
        "    c.build_parser(name)\n"
        "    assert 'torch' not in sys.modules, name\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
