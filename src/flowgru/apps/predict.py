"""The ``flowgru predict`` pipeline: discover the input's sequences, stream each through one
``DepthStreamer`` into the PNG / ``.npy`` / video sinks, skip what a previous run completed,
and write ``summary.json``. Constant memory: frames are read, flowed, run and written one at a
time (``flowgru.engine.stream``)."""

from __future__ import annotations

import re
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from flowgru.choices import DEFAULT_X264_PRESET
from flowgru.engine import jobs as job_lib
from flowgru.engine import resume
from flowgru.errors import ConfigError, DataError
from flowgru.io.depth_png import DepthBeyondPng, NonFiniteDepth


@dataclass
class PredictOptions:
    """Every option of a prediction run (the ``flowgru predict`` flags)."""

    input: str
    out: str
    checkpoint: str | None = None
    recurrence: str | None = None
    size: str | None = None  # "WxH"
    precision: str = "auto"
    channels_last: str = "auto"  # auto | on | off
    backend: str = "eager"
    overlap: bool = True
    flow: str = "dis"
    dis_preset: str = "medium"
    cameras: str | None = None  # KITTI cameras (None: 2,3); refused for a video or image folder
    npy: bool = False
    video: bool = True
    video_preset: str = DEFAULT_X264_PRESET  # x264 preset of the side-by-side video
    fps: float | None = None
    device: str = "auto"
    min_depth: float = 1e-3
    force: bool = False
    quiet: bool = False
    cuts: str = "auto"  # auto | off | FILE (flowgru.engine.cuts)
    strict: bool = False  # a video that decodes to fewer frames than it announces: exit 1


def video_path(out: Path, jobs: list, job) -> Path:
    if len(jobs) == 1:
        return out / "depth.mp4"
    return out / "videos" / (job.key.replace("/", "_") + ".mp4")


def _streamer(o: PredictOptions):
    """The model, the streamer and the settings a resumed run must match."""
    from flowgru.engine.streamer import DepthStreamer, resolve_device
    from flowgru.size import parse_size
    from flowgru.weights import checkpoint_digest, load_model, resolve_checkpoint

    size = parse_size(o.size, what="--size")
    device = resolve_device(o.device)
    checkpoint = resolve_checkpoint(o.checkpoint)
    model = load_model(o.checkpoint, map_location=device, recurrence=o.recurrence)
    flow_params = {"preset": o.dis_preset} if o.flow == "dis" else {}
    streamer = DepthStreamer(
        model,
        flow=o.flow,
        flow_params=flow_params,
        size=size,
        precision=o.precision,
        device=o.device,  # resolved again, with what auto chose: streamer.device_reason
        channels_last={"auto": None, "on": True, "off": False}[o.channels_last],
        min_depth=o.min_depth,
        backend=o.backend,
    )
    settings = {
        "checkpoint": checkpoint_digest(checkpoint),
        "config": model.config.to_dict(),
        "size": list(size) if size else None,
        "precision": streamer.precision,
        "channels_last": streamer.channels_last,
        "flow": o.flow,
        "flow_params": flow_params,
        "min_depth": o.min_depth,
        "cuts": o.cuts,
    }
    return streamer, settings, checkpoint


def check_options(o: PredictOptions) -> None:
    """ConfigError naming the flag when a number is not finite or out of its range."""
    from flowgru.numbers import PNG_MAX_DEPTH, check_number

    check_number(o.fps, "--fps", low=0, high=1000, low_open=True, optional=True)
    if not o.video and (o.fps is not None or o.video_preset != DEFAULT_X264_PRESET):
        flag = "--fps" if o.fps is not None else "--video-preset"
        raise ConfigError(f"{flag} is a setting of the video, and --no-video writes none: drop one")
    # depth is clamped to >= --min-depth and written as metres x 256 in 16 bits
    check_number(o.min_depth, "--min-depth", low=0, high=PNG_MAX_DEPTH, high_open=True)


def _check_memory(o: PredictOptions, jobs: list, settings: dict, device) -> None:
    """Refuse, before the first frame, a run size whose step cannot fit in memory."""
    from flowgru.budget import check_fits, device_memory, predict_bytes
    from flowgru.outputs import show

    free = device_memory(device)
    for job in jobs:
        h, w = job.info["size"]
        if settings["size"] is not None:
            w, h = settings["size"]
        what = (
            f"--size {w}x{h}"
            if settings["size"] is not None
            else f"{show(job.info['files'][0])}: a frame of {w}x{h}"
        )
        need = predict_bytes(w, h, settings["config"]["width"])
        check_fits(
            need,
            f"{what} (model width {settings['config']['width']:g})",
            "choose a smaller --size",
            available=free,
        )


# a video's frame count is its container's duration x fps, which can be off by a frame or two
VIDEO_COUNT_SLACK = 2


def short_video(job, decoded: int) -> str | None:
    """The warning for a video that decoded to fewer frames than its header announces
    (truncated or damaged), else None."""
    expected = job.count
    if job.info.get("kind") != "video" or expected is None:
        return None
    if decoded >= expected - VIDEO_COUNT_SLACK:
        return None
    from flowgru.outputs import show

    return (
        f"{show(job.info['files'][0])}: decoded {decoded} of the {expected} frames its header "
        "announces (a truncated or damaged file, or a variable frame rate: one map per coded "
        "frame); depth was written for those decoded"
    )


def input_warnings(o: PredictOptions, jobs: list) -> list[str]:
    """What of the input will not be used as asked, found before any work: gaps in an image
    folder's frame numbers, a ``--size`` that stretches the frames, ``--cuts`` entries that
    apply to no frame. Each is a warning line
    (and in ``summary.json``), an error under ``--strict``."""
    found = [j.info.get("gap") for j in jobs]
    found += [_stretched(o.size, job) for job in jobs]
    if o.cuts not in ("auto", "off"):
        from flowgru.engine.cuts import unused_cuts

        slack = {"video": VIDEO_COUNT_SLACK}  # a video's count is an estimate
        counts = {
            j.key: None if j.count is None else j.count + slack.get(j.info.get("kind"), 0)
            for j in jobs
        }
        found.append(unused_cuts(o.cuts, counts))
    found = [text for text in found if text]
    for text in found:
        if o.strict:
            raise DataError(f"{text} (--strict)")
        print(f"flowgru predict: warning: {text}", file=sys.stderr)
    return found


ASPECT_SLACK = 0.10  # a --size whose aspect differs more from the frames' stretches them


def _stretched(size_option: str | None, job) -> str | None:
    """A warning when ``--size`` stretches ``job``'s frames: the network sees the scene
    distorted by more than :data:`ASPECT_SLACK` (its depth is resized back to the frames)."""
    from flowgru.size import parse_size

    size, frames = parse_size(size_option, what="--size"), job.info.get("size")
    if size is None or not frames:
        return None
    (w, h), (fh, fw) = size, frames
    stretch = (w / h) / (fw / fh)
    if abs(stretch - 1) <= ASPECT_SLACK:
        return None
    return (
        f"{job.key}: --size {w}x{h} (aspect {w / h:.2f}) stretches its {fw}x{fh} frames "
        f"(aspect {fw / fh:.2f}) by {max(stretch, 1 / stretch):.2f}x; the network sees the "
        "scene distorted: give a --size of the frames' aspect"
    )


def _legacy_predict_folder(folder: Path) -> bool:
    """An --out written by a flowgru predict from before ``.flowgru_outputs.json``."""
    return (folder / resume.PROGRESS_DIR).is_dir() and (folder / "summary.json").is_file()


def predict(o: PredictOptions) -> dict[str, Any]:
    """Run a prediction; returns the summary (also written to ``OUT/summary.json``)."""
    from tqdm import tqdm

    from flowgru.engine.sinks import write_summary

    check_options(o)
    out = Path(o.out)
    kind, jobs, folder = _claim(o, out)
    said = input_warnings(o, jobs)  # before any work: a warning line each, --strict: error
    streamer, settings, checkpoint = _streamer(o)
    _check_memory(o, jobs, settings, streamer.device)
    _resume_settings(o, settings, streamer)
    folder.record()
    folder.remove_orphans()  # temporary files (.NAME.flowgru-XXXXXXXX.part) of a killed run
    sinks = _sinks(o, out, jobs)
    total = None if any(j.count is None for j in jobs) else sum(j.count for j in jobs)
    bar = tqdm(total=total, unit="frame", desc="predict", disable=o.quiet, file=sys.stderr)
    start = time.perf_counter()
    try:
        pipeline = (streamer, sinks, settings)
        times, records, warnings = _run_jobs(o, out, jobs, pipeline, bar, folder)
    except BaseException:
        folder.rollback()  # a run that wrote nothing leaves no marker (nor a new --out)
        raise
    finally:
        bar.close()
    run = {"kind": kind, "jobs": jobs, "records": records, "times": times}
    summary = _summary(o, streamer, settings, checkpoint, run, time.perf_counter() - start)
    png = sinks[0]  # depths beyond the 255.996 m of a PNG: written as 65535, counted, said
    summary["depth_png_clipped"] = {"pixels": png.clipped_pixels, "maps": png.clipped_maps}
    if png.clipped_warning():
        print(f"flowgru predict: warning: {png.clipped_warning()}", file=sys.stderr)
        warnings.append(png.clipped_warning())
    mixed = resume.mixed_runs(out)  # an earlier run's sequences beside this one's
    if mixed is not None:
        print(f"flowgru predict: warning: {mixed}", file=sys.stderr)
        warnings.append(mixed)
    summary["warnings"] = said + warnings
    write_summary(out / "summary.json", summary)
    return summary


def _claim(o: PredictOptions, out: Path):
    """The input's kind and sequences, and ``--out`` claimed for the planned outputs: refused
    before any work where an output would replace what flowgru did not write."""
    from flowgru.data.groundtruth import check_not_a_data_root
    from flowgru.outputs import OutputFolder
    from flowgru.weights import resolve_checkpoint

    job_lib.check_out_folder(out)
    kind, jobs = job_lib.discover_jobs(o.input, job_lib.parse_cameras(o.cameras or "2,3"), o.fps)
    if o.cameras is not None and kind in ("video", "folder"):  # it would be ignored
        what = "a video" if kind == "video" else "a folder of images"
        raise ConfigError(
            f"--cameras {o.cameras}: {o.input} is {what}, of one camera; --cameras picks the "
            "cameras of a KITTI raw or synthetic root"
        )
    videos = [video_path(out, jobs, j).relative_to(out) if o.video else None for j in jobs]
    planned = job_lib.planned_outputs(jobs, o.npy, videos, out)
    extra = [("checkpoint", resolve_checkpoint(o.checkpoint))]
    if o.cuts not in ("auto", "off"):
        extra.append(("--cuts file", Path(o.cuts)))
    job_lib.check_output_safe(out, Path(o.input), jobs, planned, extra)
    check_not_a_data_root(out)  # predict's outputs among another root's drives: read as data
    folder = OutputFolder(out, "--out", "predict", legacy=_legacy_predict_folder)
    folder.claim(planned, write=False)  # nothing there that flowgru did not write is replaced
    if o.flow == "dis":
        job_lib.check_dis_sizes(jobs, Path(o.input))
    return kind, jobs, folder


def _resume_settings(o: PredictOptions, settings: dict, streamer) -> None:
    """A resumed sequence must match every setting that changes an output, the video's too:
    those ``_streamer`` does not know, added to ``settings``."""
    settings["video"] = {"fps": o.fps, "preset": o.video_preset} if o.video else None
    settings["backend"] = o.backend  # jit and compile fuse ops: other roundings
    settings["device"] = streamer.device.type
    if o.cuts not in ("auto", "off"):  # a cuts file edited since: its content counts
        import hashlib

        settings["cuts"] = {
            "file": o.cuts,
            "sha256": hashlib.sha256(Path(o.cuts).read_bytes()).hexdigest()[:16],
        }


def _sinks(o: PredictOptions, out: Path, jobs: list) -> list[Any]:
    from flowgru.engine.sinks import DepthPngSink, NpySink, VideoSink

    sinks: list[Any] = [DepthPngSink(out)] + ([NpySink(out)] if o.npy else [])
    if o.video:
        sinks.append(
            VideoSink(
                lambda job: video_path(out, jobs, job), fps=o.fps or 10.0, preset=o.video_preset
            )
        )
    return sinks


def _remove_stale(
    o: PredictOptions, out: Path, jobs: list, job, folder, known, old_video: str | None = None
) -> None:
    """Before ``job`` is streamed again: the outputs of a kind this run does not write that
    an earlier run of flowgru predict left for it (``.npy`` maps without ``--npy``, the video
    with ``--no-video``, or its video under the other name: ``videos/KEY.mp4`` of a run of
    several sequences, ``depth.mp4`` of a run of this one alone), which would no longer match
    its depth maps. Only flowgru's: maps a progress marker names (``known``,
    :func:`_remove_extra_maps`), the video its own marker names (``old_video``)."""
    stale: list[Path] = []
    names, unknown = known
    if not o.npy:
        count = job.count if job.count is not None else 1 + job_lib.last_map_index(out, job)
        npys = [Path(job.rel_path(i)).with_suffix(".npy") for i in range(count)]
        stale += [rel for rel in npys if unknown or rel.name in names]
    current = video_path(out, jobs, job).relative_to(out)  # this run's video (if it writes one)
    if not o.video:
        stale.append(current)
    if old_video is not None and (not o.video or Path(old_video) != current):
        stale.append(Path(old_video))
    if len(jobs) == 1:  # this sequence's video of a run of several, under its own key
        stale.append(video_path(out, [job, job], job).relative_to(out))
    for rel in stale:
        path = out / rel
        if path.is_file() and not path.is_symlink() and folder.owns(rel):
            path.unlink()


MAP_NAME = re.compile(r"\d{10}\.(png|npy)")  # a map as predict names it: NNNNNNNNNN.png


def _remove_extra_maps(o: PredictOptions, out: Path, job, frames: int, folder, known) -> None:
    """After ``job`` wrote its ``frames`` maps: flowgru predict's maps in the same folder that
    this stream did not write (an earlier input of more frames, or with other frame numbers),
    which would lie beside the new ones as if they were theirs. Only those predict's markers
    recorded (``known``: ``resume.recorded_maps``); a file of the user's named like a map
    stays."""
    maps = out / resume.maps_folder(job)
    if not maps.is_dir():
        return
    names, unknown = known
    written = {Path(job.rel_path(i)).name for i in range(frames)}
    if o.npy:
        written |= {Path(name).with_suffix(".npy").name for name in written}
    for path in maps.iterdir():
        rel = path.relative_to(out)
        if path.name in written or not MAP_NAME.fullmatch(path.name):
            continue
        if path.name not in names and not unknown:
            continue
        if path.is_file() and not path.is_symlink() and folder.owns(rel):
            path.unlink()


def _run_jobs(o: PredictOptions, out: Path, jobs: list, pipeline: tuple, bar, folder):
    """Every sequence streamed, or skipped where a previous run completed it: the stage times,
    a record per sequence and the warnings."""
    from flowgru.engine.streamer import StageTimes

    streamer, sinks, settings = pipeline
    times, records, warnings = StageTimes(), [], []
    for job in jobs:
        video = video_path(out, jobs, job) if o.video else None
        done = None if o.force else resume.completed_frames(out, job, settings, o.npy, video)
        if done is not None:
            bar.update(done)
            records.append({"key": job.key, "frames": done, "skipped": True})
            continue
        known = resume.recorded_maps(out, job)  # predict's maps there, before markers go
        old_video = resume.recorded_video(out, job)
        resume.begin_marker(out, job, known[0])  # its own old marker replaced by a pending one
        resume.drop_markers_of_folder(out, job)  # another input's maps there are replaced
        _remove_stale(o, out, jobs, job, folder, known, old_video)
        bar.set_postfix_str(job.key, refresh=False)
        seq_times, found = _stream_job(o, job, streamer, sinks, bar)
        _remove_extra_maps(o, out, job, seq_times.frames, folder, known)
        times.add(seq_times)
        short = short_video(job, seq_times.frames)
        if short is not None:
            if o.strict:
                raise DataError(f"{short} (--strict)")
            print(f"flowgru predict: warning: {short}", file=sys.stderr)
            warnings.append(short)
        rel_video = video.relative_to(out).as_posix() if video is not None else None
        resume.write_marker(out, job, seq_times.frames, settings, rel_video)
        records.append(
            {"key": job.key, "frames": seq_times.frames, "skipped": False, "cuts": found}
        )
    return times, records, warnings


def _stream_job(o: PredictOptions, job, streamer, sinks: list, bar):
    """One sequence through the streamer into the sinks: its stage times and the shot cuts
    found in it."""
    from flowgru.engine.cuts import Cuts
    from flowgru.engine.stream import stream

    cuts = Cuts.from_option(o.cuts)  # shot cuts reset the memory
    try:
        seq_times = stream(streamer, job, sinks, progress=bar, overlap=o.overlap, cuts=cuts)
    except NonFiniteDepth as exc:  # name what made it: the weights and the precision
        raise NonFiniteDepth(
            f"{exc}: the network's output for {job.key} is not finite; made by "
            f"--checkpoint {o.checkpoint or 'flowgru'} at --precision "
            f"{streamer.precision} (try --precision fp32; weights trained to diverge "
            "give this too)"
        ) from None
    except DepthBeyondPng as exc:  # a network whose output is not metres
        raise DepthBeyondPng(
            f"{exc} (the network's output for {job.key}, made by --checkpoint "
            f"{o.checkpoint or 'flowgru'})"
        ) from None
    found = cuts.end() if cuts is not None else []
    return seq_times, found


def _summary(o, streamer, settings, checkpoint, run, seconds: float) -> dict[str, Any]:
    import torch

    times, records, out = run["times"], run["records"], Path(o.out)

    def ms(stage: str) -> float | None:
        value = times.ms_per_frame(stage)
        return None if value is None else round(value, 3)

    device = streamer.device
    videos = [str(video_path(out, run["jobs"], j).relative_to(out)) for j in run["jobs"]]
    return {
        "input": str(o.input),
        "input_kind": run["kind"],
        "sequences": records,
        "frames": times.frames,
        "frames_skipped": sum(r["frames"] for r in records if r["skipped"]),
        "seconds": round(seconds, 3),
        "frames_per_second": round(times.frames / seconds, 3) if times.frames else None,
        **{f"ms_per_frame_{s}": ms(s) for s in ("read", "flow", "network", "write")},
        "precision": streamer.precision,
        "precision_reason": streamer.precision_reason,
        "channels_last": streamer.channels_last,
        "backend": o.backend,
        "overlap": o.overlap,
        "device": str(device),
        "device_name": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
        "device_reason": streamer.device_reason,
        "torch_threads": torch.get_num_threads(),
        "tf32": streamer.tf32,  # fp32 convs/matmuls as TF32 (CUDA; off for fp32 by default)
        # the network's at the end: an overlapped stream may keep one less (fast/cores.py)
        "network_threads": times.network_threads or None,
        "stages_gated": times.stages_gated,  # overlapped, taking turns as sequentially
        "model": {
            "name": o.checkpoint or "flowgru",
            "path": str(checkpoint),
            "sha256_16": settings["checkpoint"],
            "config": settings["config"],
        },
        "size": settings["size"] or "input",
        "flow": {"method": o.flow, **settings["flow_params"]},
        "min_depth": o.min_depth,
        "cuts": {"mode": o.cuts, "found": {r["key"]: r.get("cuts") for r in run["records"]}},
        "outputs": {"depth_png": True, "npy": bool(o.npy), "video": videos if o.video else None},
    }
