"""Frames per second of synthetic-drive rendering (image + depth + flow + LiDAR) at 1242×375.

    python benchmarks/bench_synthetic.py [--frames 20] [--seed 0] [--size 1242x375] [--write]

Prints frames per second by wall clock and by CPU time of this process (numpy here runs on
one core, so CPU time is the one-core figure even on a busy machine) and the wall time of
each stage; ``--write`` also times a whole drive with every file encoded and written
(``writer.write_drive``) into a temporary folder.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from flowgru.data.synthetic import lidar, render, writer
from flowgru.data.synthetic.scene import build_scene
from flowgru.size import parse_size


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--size", default="1242x375")
    ap.add_argument("--write", action="store_true", help="also time writing a whole drive")
    args = ap.parse_args()
    w, h = parse_size(args.size, minimum=16, maximum=8192, what="--size")
    intr = render.Intrinsics.kitti(w, h)
    scene = build_scene(args.seed, args.frames)
    cam, beams = render.PinholeGrid(intr), lidar.SphericalGrid()
    stages = dict.fromkeys(("cast+geometry", "shade", "flow", "lidar"), 0.0)
    prev = None
    start, cpu = time.perf_counter(), time.process_time()
    for f in range(args.frames):
        t0 = time.perf_counter()
        hit = render.cast_camera(scene, cam, f)
        t1 = time.perf_counter()
        render.shade(scene, cam, hit)
        t2 = time.perf_counter()
        if prev is not None:
            render.backward_flow(scene, cam, hit, f, prev)
        t3 = time.perf_counter()
        lidar.sweep(scene, beams, f)
        t4 = time.perf_counter()
        prev = hit["ids"]
        for k, dt in zip(stages, (t1 - t0, t2 - t1, t3 - t2, t4 - t3), strict=True):
            stages[k] += dt
    _report(f"synthetic rendering {w}x{h}, seed {args.seed}", args.frames, start, cpu)
    for k, v in stages.items():
        print(f"  {k:14s} {1000 * v / args.frames:7.1f} ms/frame (wall)")
    if args.write:
        with tempfile.TemporaryDirectory() as tmp:
            start, cpu = time.perf_counter(), time.process_time()
            writer.write_calib(Path(tmp), intr)
            writer.write_drive(Path(tmp), args.seed, args.frames, intr)
            _report("whole drive written to disk (all files)", args.frames, start, cpu)


def _report(title: str, frames: int, start: float, cpu: float) -> None:
    """Print wall-clock and CPU (one process, so about one core) frames per second."""
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    print(f"{title}: {frames} frames")
    print(f"  wall {1000 * wall / frames:7.1f} ms/frame = {frames / wall:5.2f} frames/s")
    print(f"  cpu  {1000 * cpu / frames:7.1f} ms/frame = {frames / cpu:5.2f} frames/s")


if __name__ == "__main__":
    main()
