"""``flowgru predict``: stream depth for a video, an image folder, a KITTI/synthetic root or drive.

Frames are read, flowed, run through the model and written one at a time, so memory does not
grow with the number of frames (``flowgru.infer.stream``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

from flowgru.commands import add_command
from flowgru.errors import ConfigError, DataError
from flowgru.model.config import RECURRENCES

EPILOG = """\
outputs (DIR):
  video file / image folder   DIR/depth/NNNNNNNNNN.png (frame index from 0), DIR/depth.mp4
  KITTI / synthetic / Cityscapes root, a drive or a camera folder
                              the prediction layout DIR/DATE/DRIVE/image_0X/NNNNNNNNNN.png;
                              DIR/depth.mp4 for one sequence, else DIR/videos/KEY.mp4
  always                      DIR/summary.json (frames, seconds, ms per frame, model, ...)
Depth PNGs are uint16, metres x 256, at each input frame's size. The model runs at --size
(default: each frame's own size; the authors' test protocol is --size 960x320: frames and flow
area-resized, the prediction resized back). Every sequence starts from a zero state.
A re-run skips sequences already completed with the same settings, model and input files
(--force recomputes). --out may not be, or lie inside, the input.
"""

PROGRESS_DIR = ".flowgru_progress"


def register(subparsers, name: str, help_text: str) -> argparse.ArgumentParser:
    p = add_command(subparsers, name, help_text, EPILOG)
    p.add_argument(
        "input", metavar="INPUT", help="video file, image folder, KITTI/synthetic root or drive"
    )
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument(
        "--checkpoint",
        default=None,
        metavar="C",
        help="weights file (.safetensors / .pt), a TensorFlow checkpoint of the authors' "
        "release (converted on the fly), or a bundled model name (default: flowgru)",
    )
    p.add_argument(
        "--recurrence",
        choices=RECURRENCES,
        default=None,
        help="how steps pair their inputs (default: what the checkpoint records; imports of "
        "the release: release_test, the pairing of the published numbers; see docs/model.md)",
    )
    p.add_argument(
        "--size",
        default=None,
        metavar="WxH",
        help="size the model runs at (default: the input frame size; the paper: 960x320)",
    )
    p.add_argument("--precision", choices=("fp32", "bf16"), default="fp32")
    p.add_argument(
        "--channels-last",
        choices=("auto", "on", "off"),
        default="auto",
        help="channels-last memory format (auto: on with bf16)",
    )
    p.add_argument("--flow", choices=("dis", "farneback"), default="dis", help="flow method")
    p.add_argument(
        "--dis-preset",
        choices=("ultrafast", "fast", "medium"),
        default="medium",
        help="DIS preset (medium, as the authors)",
    )
    p.add_argument(
        "--cameras",
        default="2,3",
        metavar="2,3",
        help="KITTI cameras to predict (comma-separated numbers; default 2,3)",
    )
    p.add_argument("--npy", action="store_true", help="also write float32 .npy depth maps")
    p.add_argument("--no-video", action="store_true", help="do not write the side-by-side video")
    p.add_argument(
        "--fps", type=float, default=None, help="video frame rate (default: the input's, or 10)"
    )
    p.add_argument(
        "--device", default="auto", metavar="cpu|cuda|auto", help="torch device (default auto)"
    )
    p.add_argument("--min-depth", type=float, default=1e-3, help="lower clamp of the depth, metres")
    p.add_argument("--force", action="store_true", help="recompute completed sequences")
    p.add_argument(
        "--cuts",
        default="auto",
        metavar="auto|off|FILE",
        help="shot cuts reset the memory: auto-detect (default), off, or a file of frame indices",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
    return p


# -- inputs ----------------------------------------------------------------------------------
def _parse_cameras(text: str) -> tuple[str, ...]:
    try:
        numbers = [int(t) for t in str(text).replace(" ", "").split(",") if t]
    except ValueError:
        raise ConfigError(f"--cameras must be numbers like 2,3, got {text!r}") from None
    if not numbers:
        raise ConfigError("--cameras is empty")
    return tuple(f"image_{n:02d}" for n in numbers)


def _sequence_job(sequence, fps: float | None):
    from flowgru.infer.stream import StreamJob

    frames = list(sequence.frames)

    def read():
        for frame in frames:
            yield sequence.read_image(frame)

    return StreamJob(
        key=sequence.key,
        frames=read,
        rel_path=lambda i: Path(sequence.relative_path(frames[i], ".png")),
        count=len(frames),
        fps=fps,
        info={
            "kind": sequence.kind,
            "first_frame": frames[0],
            "files": [sequence.images[f] for f in frames],
            "size": sequence.size,
        },
    )


def _source_job(source, fps: float | None = None):
    from flowgru.infer.stream import StreamJob

    return StreamJob(
        key=source.name,
        frames=lambda: iter(source),
        rel_path=lambda i: Path("depth", f"{i:010d}.png"),
        count=source.frame_count,
        fps=fps or source.fps,
        info={
            "kind": "video" if source.path.is_file() else "folder",
            "files": list(getattr(source, "files", None) or [source.path]),
            "size": source.size,
        },
    )


def _kitti_ancestor(path: Path) -> tuple[Path, str] | None:
    """(root, key prefix) when ``path`` is a date, drive or camera folder inside a KITTI root."""
    from flowgru.data.kitti import is_kitti_root

    parts: list[str] = []
    current = path
    for _ in range(3):
        parts.insert(0, current.name)
        current = current.parent
        if current == current.parent:
            return None
        if is_kitti_root(current):
            prefix = "/".join(parts)
            if len(parts) == 3 and parts[2] == "data":
                return None
            return current, prefix
    return None


def discover_jobs(
    input_path: str | os.PathLike, cameras: tuple[str, ...], fps: float | None = None
) -> tuple[str, list]:
    """(input kind, jobs) for a video, an image folder, a data root or part of a KITTI root."""
    from flowgru.data.groundtruth import detect_layout, list_sequences
    from flowgru.data.video import IMAGE_EXTENSIONS, open_frames

    path = Path(input_path)
    if not path.exists():
        raise DataError(f"{path}: input not found")
    if path.is_file():
        return "video", [_source_job(open_frames(path), fps)]
    if not os.access(path, os.R_OK | os.X_OK):
        raise DataError(f"{path}: folder is not readable")

    sequences = None
    kind = None
    try:
        layout = detect_layout(path)
    except DataError:
        layout = None
    if layout is not None:
        sequences = list_sequences(path, gt="none") if layout == "kitti" else list_sequences(path)
        kind = f"{layout} root"
    else:
        has_images = any(
            p.suffix.lower() in IMAGE_EXTENSIONS and p.is_file() for p in path.iterdir()
        )
        found = None if has_images else _kitti_ancestor(path.resolve())
        if found is not None:
            root, prefix = found
            sequences = [
                s
                for s in list_sequences(root, gt="none")
                if s.key == prefix or s.key.startswith(prefix + "/")
            ]
            kind = "kitti " + ("date", "drive", "camera")[prefix.count("/")]
        elif has_images:
            return "folder", [_source_job(open_frames(path), fps)]
        else:
            raise DataError(
                f"{path}: not a video, an image folder, a KITTI raw / synthetic / Cityscapes "
                "root, or a date, drive or camera folder of a KITTI root"
            )
    if kind.startswith("kitti"):
        all_sequences = sequences
        sequences = [s for s in sequences if s.key.rsplit("/", 1)[-1] in cameras]
        if not sequences:
            found_cams = sorted({s.key.rsplit("/", 1)[-1] for s in all_sequences}) or ["none"]
            raise DataError(
                f"{path}: no sequences for cameras {', '.join(cameras)} "
                f"(found: {', '.join(found_cams)})"
            )
    if not sequences:
        raise DataError(f"{path}: holds no sequences")
    default_fps = 17.0 if kind.startswith("cityscapes") else 10.0
    return kind, [_sequence_job(s, fps or default_fps) for s in sequences]


# -- safety ----------------------------------------------------------------------------------
def _check_out_folder(out: Path) -> None:
    """DataError when ``--out`` (or a folder above it) is a file, or cannot be written."""
    if out.exists() and not out.is_dir():
        raise DataError(f"{out}: --out exists and is not a folder")
    for parent in out.absolute().parents:
        if parent.exists():
            if not parent.is_dir():
                raise DataError(f"{out}: --out lies under {parent}, which is a file")
            target = out if out.exists() else parent
            if not os.access(target, os.W_OK | os.X_OK):
                raise DataError(f"{target}: not writable (read-only or no permission)")
            break


def _inside(path: Path, folder: Path) -> bool:
    return path == folder or folder in path.parents


def check_output_safe(out: Path, input_path: Path, jobs: list) -> None:
    """Refuse an --out that would write over or among the inputs.

    ``--out`` may not equal or lie inside the input (a folder), and no output file of any job
    may be one of its input files (depth maps would replace the frames they come from).
    """
    out_r = out.resolve()
    in_r = input_path.resolve()
    if input_path.is_dir() and _inside(out_r, in_r):
        raise DataError(
            f"{out}: --out is {'the input folder' if out_r == in_r else 'inside the input'} "
            f"{input_path}; predictions would be written among (or over) the frames: choose "
            "another folder"
        )
    for job in jobs:
        parents: dict[Path, Path] = {}  # resolve each input folder once, not every file
        inputs = set()
        for p in job.info.get("files", []):
            if p.parent not in parents:
                parents[p.parent] = p.parent.resolve()
            inputs.add(parents[p.parent] / p.name)
        if not any(_inside(p, out_r) for p in inputs):
            continue  # no input file under --out: nothing there can be overwritten
        outputs = [out_r / job.rel_path(i) for i in range(job.count or 0)]
        outputs += [p.with_suffix(".npy") for p in outputs]
        outputs += [out_r / "summary.json", out_r / "depth.mp4"]
        hit = next((p for p in outputs if p in inputs), None)
        if hit is not None:
            raise DataError(
                f"{out}: --out would overwrite the input file {hit}; choose another folder"
            )


def _check_dis_sizes(jobs: list, input_path: Path) -> None:
    """DataError naming the input when its frames are too small for DIS flow."""
    from flowgru.flow.backends import check_dis_size

    for job in jobs:
        h, w = job.info["size"]
        files = job.info.get("files") or [input_path]
        check_dis_size(h, w, what=f"{files[0]}: frames")


# -- resumption ------------------------------------------------------------------------------
def _file_digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:16]


def _content_digest(path: Path, limit: int = 1 << 20) -> str:
    """SHA-256 of the first and last ``limit`` bytes of a file (all of a small one)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        h.update(f.read(limit))
        size = f.seek(0, os.SEEK_END)
        if size > limit:
            f.seek(max(limit, size - limit))
            h.update(f.read(limit))
    return h.hexdigest()


def input_identity(files: list[Path]) -> str:
    """Digest of a job's input: every file's name, size and mtime, and the content of the
    first and last file. Another input under the same name and frame count gets another
    digest, so a re-run recomputes instead of trusting outputs made from something else."""
    h = hashlib.sha256()
    for path in files:
        st = path.stat()
        h.update(f"{path.resolve()}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    if files:
        for path in (files[0], files[-1]):
            h.update(_content_digest(path).encode())
    return h.hexdigest()[:32]


def _marker(out: Path, key: str) -> Path:
    return out / PROGRESS_DIR / (key.replace("/", "__") + ".json")


def _outputs(out: Path, job, count: int, npy: bool) -> list[Path]:
    paths = []
    for i in range(count):
        rel = job.rel_path(i)
        paths.append(out / rel)
        if npy:
            paths.append((out / rel).with_suffix(".npy"))
    return paths


def _completed_frames(out: Path, job, settings: dict, npy: bool, video: Path | None) -> int | None:
    """Frames of ``job`` already completed with these ``settings`` (None: recompute it)."""
    marker = _marker(out, job.key)
    try:
        data = json.loads(marker.read_text())
    except (OSError, ValueError):
        return None
    if data.get("settings") != settings or not isinstance(data.get("frames"), int):
        return None
    if data.get("input") != input_identity(job.info["files"]):
        return None
    exact_count = job.count is not None and job.info.get("kind") != "video"
    if exact_count and data["frames"] != job.count:
        return None
    if video is not None and not video.is_file():
        return None
    if not all(p.is_file() for p in _outputs(out, job, data["frames"], npy)):
        return None
    return data["frames"]


# -- run -------------------------------------------------------------------------------------
def _video_path(out: Path, jobs: list, job) -> Path:
    if len(jobs) == 1:
        return out / "depth.mp4"
    return out / "videos" / (job.key.replace("/", "_") + ".mp4")


def run(args: argparse.Namespace) -> int:
    import torch
    from tqdm import tqdm

    from flowgru.atomic import remove_orphans, write_text
    from flowgru.infer.sinks import DepthPngSink, NpySink, VideoSink, write_summary
    from flowgru.infer.stream import DepthStreamer, StageTimes, parse_size, resolve_device, stream
    from flowgru.model.checkpoint import checkpoint_digest, load_model, resolve_checkpoint

    out = Path(args.out)
    size = parse_size(args.size)
    cameras = _parse_cameras(args.cameras)
    device = resolve_device(args.device)
    _check_out_folder(out)

    kind, jobs = discover_jobs(args.input, cameras, args.fps)
    check_output_safe(out, Path(args.input), jobs)
    if args.flow == "dis":
        _check_dis_sizes(jobs, Path(args.input))
    checkpoint = resolve_checkpoint(args.checkpoint)
    model = load_model(args.checkpoint, map_location=device, recurrence=args.recurrence)
    channels_last = {"auto": None, "on": True, "off": False}[args.channels_last]
    flow_params = {"preset": args.dis_preset} if args.flow == "dis" else {}
    from flowgru.infer.cuts import Cuts

    cuts = Cuts.from_option(args.cuts)
    streamer = DepthStreamer(
        model,
        flow=args.flow,
        flow_params=flow_params,
        size=size,
        precision=args.precision,
        device=device,
        channels_last=channels_last,
        min_depth=args.min_depth,
    )
    settings = {
        "checkpoint": checkpoint_digest(checkpoint),
        "config": model.config.to_dict(),
        "size": list(size) if size else None,
        "precision": args.precision,
        "channels_last": streamer.channels_last,
        "flow": args.flow,
        "flow_params": flow_params,
        "min_depth": args.min_depth,
        "cuts": args.cuts,
    }
    streamer.cuts = cuts

    remove_orphans(out)  # temporary files (.NAME.XXXXXXXX.part) of a killed run
    sinks: list[Any] = [DepthPngSink(out)]
    if args.npy:
        sinks.append(NpySink(out))
    if not args.no_video:
        sinks.append(VideoSink(lambda job: _video_path(out, jobs, job), fps=args.fps or 10.0))

    total = None if any(j.count is None for j in jobs) else sum(j.count for j in jobs)
    bar = tqdm(
        total=total,
        unit="frame",
        desc="predict",
        disable=args.quiet,
        file=sys.stderr,
        dynamic_ncols=True,
    )
    times = StageTimes()
    records = []
    start = time.perf_counter()
    try:
        for job in jobs:
            video = None if args.no_video else _video_path(out, jobs, job)
            done = None if args.force else _completed_frames(out, job, settings, args.npy, video)
            if done is not None:
                bar.update(done)
                records.append({"key": job.key, "frames": done, "skipped": True})
                continue
            _marker(out, job.key).unlink(missing_ok=True)
            bar.set_postfix_str(job.key, refresh=False)
            if cuts is not None:
                cuts.begin(job.key)
            seq_times = stream(streamer, job, sinks, progress=bar)
            found = cuts.end() if cuts is not None else []
            times.add(seq_times)
            marker = {
                "frames": seq_times.frames,
                "settings": settings,
                "input": input_identity(job.info["files"]),
            }
            write_text(_marker(out, job.key), json.dumps(marker, indent=1))
            records.append(
                {"key": job.key, "frames": seq_times.frames, "skipped": False, "cuts": found}
            )
    finally:
        bar.close()
    seconds = time.perf_counter() - start

    def ms(stage: str) -> float | None:
        value = times.ms_per_frame(stage)
        return None if value is None else round(value, 3)

    summary = {
        "input": str(args.input),
        "input_kind": kind,
        "sequences": records,
        "frames": times.frames,
        "frames_skipped": sum(r["frames"] for r in records if r["skipped"]),
        "seconds": round(seconds, 3),
        "frames_per_second": round(times.frames / seconds, 3) if times.frames else None,
        "ms_per_frame_read": ms("read"),
        "ms_per_frame_flow": ms("flow"),
        "ms_per_frame_network": ms("network"),
        "ms_per_frame_write": ms("write"),
        "precision": args.precision,
        "channels_last": streamer.channels_last,
        "device": str(device),
        "device_name": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
        "torch_threads": torch.get_num_threads(),
        "model": {
            "name": args.checkpoint or "flowgru",
            "path": str(checkpoint),
            "sha256_16": settings["checkpoint"],
            "config": model.config.to_dict(),
        },
        "size": list(size) if size else "input",
        "flow": {"method": args.flow, **flow_params},
        "min_depth": args.min_depth,
        "cuts": {"mode": args.cuts, "found": {r["key"]: r.get("cuts") for r in records}},
        "outputs": {
            "depth_png": True,
            "npy": bool(args.npy),
            "video": None
            if args.no_video
            else [str(_video_path(out, jobs, j).relative_to(out)) for j in jobs],
        },
    }
    write_summary(out / "summary.json", summary)
    if not args.quiet:
        fps = summary["frames_per_second"]
        print(
            f"{times.frames} frames in {seconds:.1f} s"
            + (
                f" ({fps:.2f} frames/s; flow {ms('flow')} ms, network {ms('network')} ms per frame)"
                if fps
                else ""
            )
            + f"; outputs in {out}",
            file=sys.stderr,
        )
    return 0
