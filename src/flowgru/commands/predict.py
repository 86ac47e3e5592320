"""``flowgru predict``: stream depth for a video, an image folder, a KITTI/synthetic root or drive.

Frames are read, flowed, run through the model and written one at a time, so memory does not
grow with the number of frames (``flowgru.engine.stream``).
"""

from __future__ import annotations

import argparse
import sys

from flowgru.choices import BACKENDS, DIS_PRESETS, FLOW_METHODS, PRECISION_CHOICES
from flowgru.commands import add_command
from flowgru.model.config import RECURRENCES

EPILOG = """\
outputs (DIR):
  video file / image folder   DIR/depth/NNNNNNNNNN.png, DIR/depth.mp4: N is the number in
                              the frame's name (5.png, frame_0005.jpg: 0000000005.png), else
                              the position from 0 (videos, names without one numbering)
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
    p.add_argument(
        "--precision",
        choices=PRECISION_CHOICES,
        default="auto",
        help="auto (default): bf16 where the CPU has AMX or AVX512-BF16 (or on a CUDA GPU "
        "with bf16), else fp32; int8: the RGB encoder stream in AMX-INT8, the rest bf16 (CPU; "
        "calibrated on a synthetic drive, docs/performance.md)",
    )
    p.add_argument(
        "--channels-last",
        choices=("auto", "on", "off"),
        default="auto",
        help="channels-last memory format (auto: on)",
    )
    p.add_argument(
        "--backend",
        choices=BACKENDS,
        default="eager",
        help="network backend: eager, jit (traced + frozen, oneDNN conv+ReLU fusion) or "
        "compile (torch.compile with freezing; slow first frame); see docs/performance.md",
    )
    p.add_argument(
        "--no-overlap",
        action="store_true",
        help="run read+flow, network and writes one after another (default: overlapped)",
    )
    p.add_argument("--flow", choices=FLOW_METHODS, default="dis", help="flow method")
    p.add_argument(
        "--dis-preset",
        choices=DIS_PRESETS,
        default=None,
        help="DIS preset (default medium, as the authors)",
    )
    p.add_argument(
        "--cameras",
        default=None,
        metavar="2,3",
        help="KITTI cameras to predict (comma-separated numbers; default 2,3)",
    )
    p.add_argument("--npy", action="store_true", help="also write float32 .npy depth maps")
    _video_options(p)
    p.add_argument(
        "--device", default="auto", metavar="cpu|cuda|auto", help="torch device (default auto)"
    )
    p.add_argument("--min-depth", type=float, default=1e-3, help="lower clamp of the depth, metres")
    p.add_argument("--force", action="store_true", help="recompute completed sequences")
    p.add_argument(
        "--strict",
        action="store_true",
        help="exit 1 where the default warns: a video that decodes to fewer frames than it "
        "announces, gaps in an image folder's frame numbers, --cuts entries that apply to no "
        "frame",
    )
    p.add_argument(
        "--cuts",
        default="auto",
        metavar="auto|off|FILE",
        help="shot cuts reset the memory: auto-detect (default), off, or a file of frame indices",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
    return p


def _video_options(p: argparse.ArgumentParser) -> None:
    from flowgru.choices import DEFAULT_X264_PRESET, X264_PRESETS

    p.add_argument("--no-video", action="store_true", help="do not write the side-by-side video")
    p.add_argument(
        "--fps", type=float, default=None, help="video frame rate (default: the input's, or 10)"
    )
    p.add_argument(
        "--video-preset",
        choices=X264_PRESETS,
        default=DEFAULT_X264_PRESET,
        help=f"x264 preset of the video (default {DEFAULT_X264_PRESET}; medium costs ~3x the CPU)",
    )


def run(args: argparse.Namespace) -> int:
    from flowgru.process import setup_process

    setup_process()  # before torch loads: OpenMP spin bound, freed memory kept for reuse
    from flowgru.apps.predict import PredictOptions, predict
    from flowgru.engine.cuts import check_cut_option

    check_cut_option(args.cuts)  # a missing --cuts file is named, before --out is checked
    if args.dis_preset is not None and args.flow != "dis":
        from flowgru.errors import ConfigError

        raise ConfigError(f"--dis-preset is a DIS setting: --flow {args.flow} has none")

    options = PredictOptions(
        input=args.input,
        out=args.out,
        checkpoint=args.checkpoint,
        recurrence=args.recurrence,
        size=args.size,
        precision=args.precision,
        channels_last=args.channels_last,
        backend=args.backend,
        overlap=not args.no_overlap,
        flow=args.flow,
        dis_preset=args.dis_preset or "medium",
        cameras=args.cameras,
        npy=args.npy,
        video=not args.no_video,
        video_preset=args.video_preset,
        fps=args.fps,
        device=args.device,
        min_depth=args.min_depth,
        force=args.force,
        quiet=args.quiet,
        cuts=args.cuts,
        strict=args.strict,
    )
    summary = predict(options)
    if not args.quiet:
        fps, ms = summary["frames_per_second"], summary
        speed = (
            f" ({fps:.2f} frames/s; flow {ms['ms_per_frame_flow']} ms, network "
            f"{ms['ms_per_frame_network']} ms per frame)"
            if fps
            else ""
        )
        where = f" on {summary['device']}"
        if summary.get("device_reason", "requested") != "requested":
            where += f" ({summary['device_reason']})"  # what --device auto chose, and why
        skipped = [r for r in summary["sequences"] if r["skipped"]]
        kept = (
            f"; {summary['frames_skipped']} frames of {len(skipped)} sequence"
            f"{'s' * (len(skipped) > 1)} skipped, already in --out with these settings "
            "(--force recomputes)"
            if skipped
            else ""
        )
        print(
            f"{summary['frames']} frames in {summary['seconds']:.1f} s{where}{speed}{kept}; "
            f"outputs in {args.out}",
            file=sys.stderr,
        )
    return 0
