"""How the overlapped stream should share the cores (flowgru.fast.cores): end to end fps of
one streamer on one H.264 video, sequential, overlapped with the network on all torch threads,
overlapped with one thread less (and DIS on one OpenCV thread), and overlapped choosing
itself (``CoreSplit``: its trials run in the first segment, whose choice the later ones keep,
as ``flowgru predict`` keeps it from one sequence to the next). The four run in
alternating segments of one process, so that a change of load on a shared machine weighs on
each alike; prints the median fps of each and the ratios to the sequential one.

    python benchmarks/bench_cores.py [--model bundled|WIDTH] [--size 640x272] [--frames 360]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import statistics
import sys
import tempfile
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", default="bundled", help="bundled, or a width of a random model")
    parser.add_argument("--size", default="640x272", help="video (= model) size WxH")
    parser.add_argument("--frames", type=int, default=360, help="frames per configuration")
    parser.add_argument("--segment", type=int, default=60, help="frames per segment")
    parser.add_argument("--precision", default="bf16")
    parser.add_argument("--json", default=None, help="write the figures here")
    args = parser.parse_args(argv)

    from flowgru.process import setup_process

    setup_process()

    from flowgru.apps.bench import bench_model, synthetic_video_job
    from flowgru.engine.sinks import DepthPngSink, VideoSink
    from flowgru.engine.stream import chosen_split, start_with_split, stream
    from flowgru.engine.streamer import DepthStreamer
    from flowgru.fast.cores import Split
    from flowgru.size import parse_size

    width, height = parse_size(args.size)
    model = bench_model(args.model)
    streamer = DepthStreamer(model, flow="dis", precision=args.precision)
    every = Split.current()
    less = Split(max(1, every.torch_threads - 1), 1)
    configs = {  # name: (overlap, the split fixed beforehand; None = CoreSplit chooses)
        "sequential": (False, every),
        f"overlapped, {every.torch_threads} torch threads": (True, every),
        f"overlapped, {less.torch_threads} torch thread(s), 1 OpenCV": (True, less),
        "overlapped, CoreSplit (trials in the 1st segment)": (True, None),
    }
    fps: dict[str, list[float]] = {name: [] for name in configs}
    chosen = None  # CoreSplit's choice, once its trials have run
    with tempfile.TemporaryDirectory() as tmp:
        segment = synthetic_video_job(tmp, width, height, args.segment, args.segment)
        for _ in range(max(1, args.frames // args.segment)):
            for name, (overlap, split) in configs.items():
                every.apply()
                start_with_split(streamer, split if split is not None else chosen)
                out = Path(tmp, "out")
                sinks = [DepthPngSink(out), VideoSink(out / "depth.mp4")]
                fps[name].append(stream(streamer, segment, sinks, overlap=overlap).fps)
                if split is None:
                    chosen = chosen_split(streamer)
                shutil.rmtree(out, ignore_errors=True)
    every.apply()
    medians = {name: statistics.median(v) for name, v in fps.items()}
    base = medians["sequential"]
    print(f"{args.model} @ {width}x{height}, {args.precision}, segments of {args.segment} frames")
    for name, value in medians.items():
        runs = ", ".join(f"{v:.1f}" for v in fps[name])
        print(f"  {name:52s} {value:6.2f} fps ({value / base:.2f}x sequential; {runs})")
    kept = None if chosen is None else dataclasses.asdict(chosen)
    print(f"  CoreSplit kept: {kept}")
    if args.json:
        result = {"model": args.model, "size": [width, height], "fps": fps, "kept": kept}
        with open(args.json, "w") as f:
            json.dump({**result, "median_fps": medians}, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
