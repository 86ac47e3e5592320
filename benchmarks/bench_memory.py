"""Constant memory: stream 10,000 frames through the predict pipeline and compare peak RSS.

A random-texture pan is encoded to an H.264 video first (``--source video``, default) and
then streamed exactly as ``flowgru predict VIDEO`` does (video decoding, DIS flow,
``model.step``, PNG writer, colourised side-by-side video); ``--source synthetic`` feeds the
frames straight from memory instead. Peak RSS (``ru_maxrss``) is printed at frame 100 and at
the last frame; they must match within ``--tolerance-mb`` (exit status 1 otherwise).

    python benchmarks/bench_memory.py [--frames 2000] [--size 128x64] [--width 0.125]
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # kB on Linux


def current_rss_mb() -> float:
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    return pages * resource.getpagesize() / 2**20


def write_video(path: Path, frames, size: tuple[int, int], fps: float = 10.0) -> None:
    import imageio_ffmpeg

    writer = imageio_ffmpeg.write_frames(
        str(path),
        size,
        fps=fps,
        codec="libx264",
        pix_fmt_in="rgb24",
        macro_block_size=1,
        ffmpeg_log_level="error",
    )
    writer.send(None)
    for frame in frames:
        writer.send(np.ascontiguousarray(frame).tobytes())
    writer.close()


def main(argv: list[str] | None = None) -> int:
    import torch

    from flowgru.data.synthetic.frames import synthetic_frames
    from flowgru.engine.jobs import discover_jobs
    from flowgru.engine.sinks import DepthPngSink, VideoSink
    from flowgru.engine.stream import StreamJob
    from flowgru.engine.stream import stream as run_stream
    from flowgru.engine.streamer import DepthStreamer
    from flowgru.model import FlowGRU, ModelConfig
    from flowgru.process import setup_process
    from flowgru.size import parse_size

    setup_process(openmp=False)  # as flowgru predict: the process keeps its peak heap for reuse
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=10000)
    parser.add_argument("--size", default="128x64", help="frame size WxH (128x64)")
    parser.add_argument("--width", type=float, default=0.125, help="model width (0.125)")
    parser.add_argument("--precision", choices=("auto", "fp32", "bf16"), default="auto")
    parser.add_argument("--backend", choices=("eager", "jit"), default="eager")
    parser.add_argument("--no-overlap", action="store_true", help="sequential stages")
    parser.add_argument("--source", choices=("video", "synthetic"), default="video")
    parser.add_argument("--probe", type=int, default=100, help="first probe frame (100)")
    parser.add_argument("--tolerance-mb", type=float, default=5.0)
    parser.add_argument("--no-video", action="store_true", help="skip the video sink")
    parser.add_argument("--out", default=None, help="output folder (default: a temp folder)")
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    width, height = parse_size(args.size)
    torch.manual_seed(0)

    with tempfile.TemporaryDirectory(prefix="flowgru-mem-") as tmp:
        out = Path(args.out or tmp)
        if args.source == "video":
            video = Path(tmp) / "input.mp4"
            t0 = time.perf_counter()
            write_video(video, synthetic_frames(args.frames, width, height), (width, height))
            print(f"wrote {args.frames}-frame input video in {time.perf_counter() - t0:.1f} s")
            (job,) = discover_jobs(video, ("image_02",))[1]
        else:
            job = StreamJob(
                "synthetic",
                lambda: synthetic_frames(args.frames, width, height),
                lambda i: Path("depth", f"{i:010d}.png"),
                count=args.frames,
            )
        model = FlowGRU(ModelConfig(width=args.width))
        streamer = DepthStreamer(
            model, flow="dis", precision=args.precision, device="cpu", backend=args.backend
        )
        sinks = [DepthPngSink(out)]
        if not args.no_video:
            sinks.append(VideoSink(out / "depth.mp4"))
        probes: dict[int, tuple[float, float]] = {}
        start = time.perf_counter()

        def on_frame(n: int) -> None:
            if n == args.probe or n % 500 == 0:
                probes[n] = (peak_rss_mb(), current_rss_mb())
                print(
                    f"frame {n:5d}: peak RSS {probes[n][0]:8.1f} MB, current "
                    f"{probes[n][1]:8.1f} MB, {time.perf_counter() - start:6.1f} s",
                    flush=True,
                )

        times = run_stream(streamer, job, sinks, on_frame=on_frame, overlap=not args.no_overlap)
        last = times.frames
        probes[last] = (peak_rss_mb(), current_rss_mb())
        written = len(list((out / "depth").glob("*.png")))

    first = probes[args.probe][0]
    final = probes[last][0]
    growth = final - first
    ok = growth <= args.tolerance_mb and written == last
    print(
        f"peak RSS at frame {args.probe}: {first:.1f} MB; at frame {last}: {final:.1f} MB "
        f"(growth {growth:+.1f} MB, tolerance {args.tolerance_mb} MB) -> "
        + ("OK" if ok else "FAIL")
    )
    print(
        f"{last} frames, {written} PNGs; flow {times.ms_per_frame('flow'):.1f} ms, network "
        f"{times.ms_per_frame('network'):.1f} ms, write {times.ms_per_frame('write'):.1f} ms "
        "per frame"
    )
    if args.json:
        Path(args.json).write_text(
            json.dumps(
                {
                    "frames": last,
                    "size": [width, height],
                    "width": args.width,
                    "source": args.source,
                    "precision": streamer.precision,
                    "overlap": not args.no_overlap,
                    "seconds": round(times.wall_s, 1),
                    "peak_rss_mb": {str(k): round(v[0], 2) for k, v in sorted(probes.items())},
                    "current_rss_mb": {str(k): round(v[1], 2) for k, v in sorted(probes.items())},
                    "growth_mb": round(growth, 2),
                    "ok": ok,
                },
                indent=2,
            )
            + "\n"
        )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
