"""Stabiliser speed per frame at 640×272 (the issue's target: ≥ 30 frames/s), not a test.

Frames: a camera panning over a random texture (``flowgru.data.synthetic.frames.synthetic_frames``);
depth: a smooth random map with per-frame noise. Timed per frame, in one run: the DIS flow
(the preset ``flowgru stabilize`` uses, ``fast``, and ``medium`` as a same-run reference), the
filter alone, and the full step (flow + cut check + filter). Frames and maps are made before
timing; file reading and writing are not included. OpenCV threads: ``--threads`` (default 1).

    python benchmarks/bench_stabilize.py [--frames 100] [--threads 1] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import time

import cv2
import numpy as np

from flowgru.data.synthetic.frames import synthetic_frames
from flowgru.engine.cuts import CutDetector
from flowgru.flow.backends import get_backend
from flowgru.stabilize import DepthStabilizer

W, H = 640, 272


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    cv2.setNumThreads(args.threads)
    frames = list(synthetic_frames(args.frames + 1, W, H, seed=0))
    rng = np.random.default_rng(0)
    base = cv2.resize(rng.uniform(3, 60, (17, 40)).astype(np.float32), (W, H))
    depths = [base * (1 + 0.05 * rng.standard_normal((H, W)).astype(np.float32)) for _ in frames]

    def timed(fn) -> float:
        start = time.perf_counter()
        for i in range(1, len(frames)):
            fn(i)
        return 1000 * (time.perf_counter() - start) / (len(frames) - 1)

    results = {}
    for preset in ("fast", "medium"):
        flow = get_backend("dis", preset=preset)
        results[f"flow_{preset}_ms"] = timed(lambda i, f=flow: f(frames[i - 1], frames[i]))
    flow = get_backend("dis", preset="fast")
    flows = [None] + [flow(frames[i - 1], frames[i]) for i in range(1, len(frames))]
    stab = DepthStabilizer()
    stab.step(depths[0], frames[0], None)
    results["filter_ms"] = timed(lambda i: stab.step(depths[i], frames[i], flows[i]))
    det = CutDetector()
    results["cut_check_ms"] = timed(lambda i: det(frames[i - 1], frames[i], flows[i]))
    stab.reset()
    stab.step(depths[0], frames[0], None)

    def full(i: int) -> None:
        fl = flow(frames[i - 1], frames[i])
        det(frames[i - 1], frames[i], fl)
        stab.step(depths[i], frames[i], fl)

    results["full_ms"] = timed(full)
    results["full_fps"] = 1000.0 / results["full_ms"]
    results.update(size=f"{W}x{H}", frames=args.frames, threads=args.threads)
    for key, value in results.items():
        print(f"{key:16s} {value:.2f}" if isinstance(value, float) else f"{key:16s} {value}")
    if args.json:
        from flowgru.atomic import write_text

        write_text(args.json, json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
