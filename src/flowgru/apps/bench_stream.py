"""The end-to-end measurement of ``flowgru bench`` (``--stream``): a synthetic video streamed as
``flowgru predict VIDEO`` streams it, sequential and overlapped in alternating segments, with
the CPU time of this process and of its ffmpeg children (:mod:`flowgru.apps.bench`)."""

from __future__ import annotations

import dataclasses
import itertools
import os
import resource
import shutil
import tempfile
from pathlib import Path
from typing import Any

from flowgru.choices import DEFAULT_X264_PRESET

STAGES = ("read", "flow", "network", "write")


def cpu_seconds() -> tuple[float, float]:
    """CPU seconds (user + system) of this process and of its exited children (ffmpeg)."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime, children.ru_utime + children.ru_stime


def synthetic_video_job(folder: str | os.PathLike, width: int, height: int, frames: int, take: int):
    """A random-texture pan of ``frames`` frames encoded as ``folder/input.mp4`` (H.264, as a
    user's video is read) and its job, each run of which reads the first ``take`` frames."""
    from flowgru.data.synthetic.frames import synthetic_frames
    from flowgru.engine.jobs import discover_jobs
    from flowgru.engine.sinks import H264Writer

    video = Path(folder, "input.mp4")
    writer = H264Writer(video, width, height, 10.0, 8.0)
    for rgb in synthetic_frames(frames, width, height, seed=3):
        writer.send(rgb.tobytes())
    writer.close()
    (job,) = discover_jobs(video, ("image_02",))[1]
    return dataclasses.replace(job, frames=lambda: itertools.islice(iter(job.frames()), take))


def time_stream(
    model_name: str,
    size: tuple[int, int],
    frames: int,
    precision: str,
    backend: str,
    device: str,
    variant: str = "official",
    flow_params: dict | None = None,
    segments: int = 4,
    video_preset: str = DEFAULT_X264_PRESET,
) -> dict[str, Any]:
    """End to end as ``flowgru predict VIDEO --out DIR`` runs it: ``frames`` frames each
    sequential and overlapped, in ``segments`` alternating segments."""
    from flowgru.apps.bench_rows import bench_model
    from flowgru.engine.streamer import DepthStreamer

    model = bench_model(model_name, variant)
    streamer = DepthStreamer(
        model,
        flow="dis",
        flow_params=flow_params or {"preset": "medium"},
        precision=precision,
        device=device,
        backend=backend,
    )
    result: dict[str, Any] = {
        "model": model_name,
        "width": model.config.width,
        "size": list(size),
        "frames": frames,
        "precision": streamer.precision,
        "backend": backend,
        "device": str(streamer.device),
        "tf32": streamer.tf32,
        "video_preset": video_preset,
    }
    with tempfile.TemporaryDirectory() as tmp:
        totals, cpu = _alternate(streamer, tmp, size, frames, segments, video_preset)
        for overlap, times in totals.items():
            result["overlapped" if overlap else "sequential"] = _mode_figures(times, cpu[overlap])
        result["segments"] = segments
    result["fps_end_to_end"] = result["overlapped"]["fps_end_to_end"]
    result["overlap_speedup"] = round(
        result["overlapped"]["fps_end_to_end"] / result["sequential"]["fps_end_to_end"], 3
    )
    return result


def _alternate(streamer, tmp: str, size, frames: int, segments: int, video_preset: str):
    """Sequential and overlapped alternate, segment by segment, so that a change of load on a
    shared machine hits both alike; each segment is a sequence of its own. Returns the stage
    times and the CPU seconds (this process, ffmpeg children) of each mode."""
    from flowgru.engine.sinks import DepthPngSink, VideoSink
    from flowgru.engine.stream import stream
    from flowgru.engine.streamer import StageTimes

    per_segment = max(2, -(-frames // segments))
    segment = synthetic_video_job(tmp, size[0], size[1], frames, per_segment)
    totals = {False: StageTimes(), True: StageTimes()}
    cpu = {False: [0.0, 0.0], True: [0.0, 0.0]}  # seconds: this process, ffmpeg children
    for k in range(segments):
        for overlap in (False, True):
            out = Path(tmp, f"out_{overlap}_{k}")
            sinks = [DepthPngSink(out), VideoSink(out / "depth.mp4", preset=video_preset)]
            before = cpu_seconds()
            totals[overlap].add(stream(streamer, segment, sinks, overlap=overlap))
            after = cpu_seconds()  # ffmpeg (decode, encode) has exited: it is counted
            cpu[overlap] = [c + a - b for c, a, b in zip(cpu[overlap], after, before)]
            shutil.rmtree(out, ignore_errors=True)
    return totals, cpu


def _mode_figures(times, cpu: list[float]) -> dict[str, Any]:
    """One mode's (sequential or overlapped) figures from its stage times and CPU seconds."""
    return {
        "frames": times.frames,
        "fps_end_to_end": round(times.fps, 3),
        "ms_per_frame_wall": round(times.ms_per_frame("wall"), 3),
        "ms_per_frame_stage": {s: round(times.ms_per_frame(s), 3) for s in STAGES},
        "network_threads": times.network_threads,  # overlapped: the kept core split
        "stages_gated": times.stages_gated,  # overlapped: the stages took turns
        "cpu_ms_per_frame": {
            name: round(1000.0 * seconds / times.frames, 3)
            for name, seconds in zip(("process", "ffmpeg"), cpu)
        },
    }
