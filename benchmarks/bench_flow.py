"""Flow time per frame at 1242×375: DIS (each preset) and Farnebäck.

Uses consecutive frames of the KITTI snippet, ``$FLOWGRU_SHARED/data/kitti_raw_snippet``
(default: the folder ``shared`` beside the repository; the snippet cannot ship with the
repository: docs/data.md, "Test data", says what it is and how to make one from the KITTI raw
download); a random texture shifted by a few pixels where it is absent. Single-threaded OpenCV
by default (``--threads`` to change).

    python benchmarks/bench_flow.py [--frames 10] [--threads 1] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import cv2
import numpy as np

from flowgru.flow.backends import get_backend


def snippet_dir() -> Path:
    shared = os.environ.get("FLOWGRU_SHARED")
    base = Path(shared) if shared else Path(__file__).resolve().parents[1] / ".." / "shared"
    return base / "data" / "kitti_raw_snippet"


def load_frames(count: int) -> tuple[list[np.ndarray], str]:
    root = snippet_dir()
    if root.is_dir():
        from flowgru.data.groundtruth import list_sequences

        s = list_sequences(root, gt="none")[0]
        return [s.read_image(f) for f in s.frames[: count + 1]], "KITTI snippet"
    rng = np.random.default_rng(0)
    base = cv2.GaussianBlur(rng.integers(0, 256, (395, 1282, 3), dtype=np.uint8), (5, 5), 1.5)
    frames = [
        np.ascontiguousarray(base[10 + i % 3 : 385 + i % 3, 20 + i : 1262 + i])
        for i in range(count + 1)
    ]
    return frames, "random texture"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=10)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    cv2.setNumThreads(args.threads)
    frames, source = load_frames(args.frames)
    h, w = frames[0].shape[:2]
    print(f"{source}, {w}x{h}, {len(frames) - 1} frame pairs, {args.threads} OpenCV thread(s)")
    results = {}
    for name, params in [
        ("dis", {"preset": "ultrafast"}),
        ("dis", {"preset": "fast"}),
        ("dis", {"preset": "medium"}),
        ("farneback", {}),
    ]:
        backend = get_backend(name, **params)
        backend(frames[0], frames[1])  # warm-up
        t0 = time.perf_counter()
        for prev, cur in zip(frames, frames[1:]):
            backend(prev, cur)
        ms = 1000 * (time.perf_counter() - t0) / (len(frames) - 1)
        label = f"{name}-{params['preset']}" if params else name
        results[label] = round(ms, 2)
        print(f"{label:16s} {ms:8.1f} ms/frame")
    if args.json:
        args.json.write_text(
            json.dumps({"source": source, "size": [w, h], "ms_per_frame": results}, indent=2)
        )


if __name__ == "__main__":
    main()
