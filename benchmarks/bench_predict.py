"""Network and flow ms/frame of the predict pipeline: fp32 vs bf16 (+channels-last) at
960×320 for the full official model (width 1) and smaller widths. Same as ``flowgru bench``.

    python benchmarks/bench_predict.py [--width 1,0.5,0.25] [--frames 5] [--json FILE]
"""

from __future__ import annotations

import sys

from flowgru.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", *sys.argv[1:]]))
