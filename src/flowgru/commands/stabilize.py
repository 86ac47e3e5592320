"""``flowgru stabilize``: causal, training-free flicker removal for any per-frame depth."""

from __future__ import annotations

import argparse
import json
import sys

from flowgru.commands import add_command

EPILOG = """\
PRED: a folder of per-frame maps (.png uint16 at --png-scale, .npy, float .tif; natural name
order), flowgru predict's output folder, or one T x H x W .npz/.npy array (Video Depth
Anything). FRAMES: the video file or image folder the predictions came from (one frame per
prediction). Each frame: the previous output is warped by the backward DIS flow, brought to
the new frame's scale (median ratio) and blended with the new map by a per-pixel confidence
(photometric match x depth agreement). Shot cuts restart the filter (--cuts).
Outputs: OUT/depth/NNNNNNNNNN.png (metres x 256; N: the frame's number in a numbered image folder,
else in the prediction's file name, else its position), --npy, --video OUT/depth.mp4,
OUT/summary.json; nothing is left in OUT when an input is bad. Maps are metres: a negative depth,
or a map mostly beyond the 255.996 m a PNG holds (millimetres?), is refused; an input pixel
without depth (0, or disparity <= 0) is written as 0 (no depth); both are counted and said.
"""


def register(subparsers, name: str, help_text: str) -> argparse.ArgumentParser:
    p = add_command(subparsers, name, help_text, EPILOG)
    p.add_argument("--pred", required=True, metavar="DIR", help="per-frame depth predictions")
    p.add_argument("--frames", required=True, metavar="VIDEO_OR_DIR", help="the input frames")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--pred-kind", choices=("depth", "disparity", "inverse-depth"), default="depth")
    p.add_argument("--png-scale", type=float, default=256.0, help="PNG value per unit (256)")
    p.add_argument("--dis-preset", choices=("ultrafast", "fast", "medium"), default="fast")
    p.add_argument("--cuts", default="auto", metavar="auto|off|FILE", help="shot cuts")
    p.add_argument(
        "--strength",
        type=float,
        default=None,
        metavar="W",
        help="largest weight of the history, 0..1 (default 0.95)",
    )
    p.add_argument("--npy", action="store_true", help="also write float32 .npy maps")
    p.add_argument("--video", action="store_true", help="write a side-by-side depth.mp4")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from flowgru.numbers import check_number, check_png_scale
    from flowgru.stabilize import StabilizerParams, stabilize

    check_png_scale(args.png_scale, "--png-scale")
    said = _check_cuts(args.cuts, args.frames)  # printed now, recorded in summary.json
    params = StabilizerParams()
    if args.strength is not None:
        params.w_max = check_number(args.strength, "--strength", low=0, high=1)
    # delay: a run refused before its first frame prints its one error line, no empty bar
    bar = tqdm(unit="frame", desc="stabilize", disable=args.quiet, file=sys.stderr, delay=1.0)
    try:
        summary = stabilize(
            args.pred,
            args.frames,
            args.out,
            pred_kind=args.pred_kind,
            png_scale=args.png_scale,
            dis_preset=args.dis_preset,
            cuts=args.cuts,
            npy=args.npy,
            video=args.video,
            params=params,
            progress=bar,
            warnings=said,
        )
    finally:
        bar.close()
    for warning in summary["warnings"][len(said) :]:  # clipped or without depth: said
        print(f"flowgru stabilize: warning: {warning}", file=sys.stderr)
    if not args.quiet:
        print(json.dumps({k: summary[k] for k in ("frames", "cuts", "ms_per_frame")}))
    return 0


def _check_cuts(option: str, frames: str) -> list[str]:
    """Before any work: a --cuts file is named when missing (not blamed on --out), and its
    entries that apply to no frame of FRAMES are said in a warning line."""
    from flowgru.data.video import open_frames
    from flowgru.engine.cuts import check_cut_option, unused_cuts
    from flowgru.errors import FlowGRUError

    check_cut_option(option)
    if option in ("auto", "off", None):
        return []
    try:
        source = open_frames(frames)
    except FlowGRUError:  # stabilize names what is wrong with FRAMES
        return []
    count = source.frame_count
    if count is not None and source.path.is_file():
        count += 2  # a video's count is its duration x fps, off by a frame or two
    text = unused_cuts(option, {source.name: count})
    if text:
        print(f"flowgru stabilize: warning: {text}", file=sys.stderr)
    return [text] if text else []
