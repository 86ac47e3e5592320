"""``flowgru export``: one model step with explicit state as an ONNX graph, checked with
onnxruntime against PyTorch."""

from __future__ import annotations

import argparse
import json
import sys

from flowgru.commands import add_command

EPILOG = """\
graph: (frame 1x3xHxW RGB [0,1], prev_frame, flow 1x2xHxW backward pixels, state)
       -> (depth 1x1xHxW metres, new_state). First frame: prev_frame = frame, zero flow and
       state. Feed new_state back as state on the next frame.
       Height and width are dynamic (checked at --size and at a second size) unless --static
       (fixed at --size). --int8 also writes FILE.int8.onnx, statically quantised.
"""


def register(subparsers, name: str, help_text: str) -> argparse.ArgumentParser:
    p = add_command(subparsers, name, help_text, EPILOG)
    p.add_argument(
        "--checkpoint", default=None, metavar="C", help="weights file or bundled model name"
    )
    p.add_argument("--onnx", required=True, metavar="FILE", help="ONNX file to write")
    p.add_argument(
        "--size", default="960x320", metavar="WxH", help="check size, or the fixed size (960x320)"
    )
    p.add_argument("--static", action="store_true", help="fixed height and width (--size)")
    p.add_argument(
        "--int8", action="store_true", help="also write an int8 (QDQ) copy, FILE.int8.onnx"
    )
    p.add_argument("--opset", type=int, default=17, help="ONNX opset (>= 16; default 17)")
    p.add_argument("--no-check", action="store_true", help="skip the onnxruntime comparison")
    p.add_argument("--json", metavar="FILE", help="also write the export report as JSON")
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace an existing output file that flowgru export did not write (default: "
        "refused; its own earlier outputs are replaced)",
    )
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from flowgru.apps.export import MIN_OPSET, export_onnx, max_opset
    from flowgru.atomic import write_text
    from flowgru.errors import ConfigError
    from flowgru.numbers import check_number
    from flowgru.outputs import prepare_files
    from flowgru.size import parse_size
    from flowgru.weights import load_model, resolve_checkpoint

    check_number(args.opset, "--opset", low=MIN_OPSET, high=max_opset(), integer=True)
    size = parse_size(args.size, what="--size")
    if size is None:
        raise ConfigError("export needs --size WxH")
    from flowgru import budget

    budget.check_fits(  # one traced step, and onnxruntime's run of it, at --size
        budget.predict_bytes(*size, 1.0),
        f"export at --size {size[0]}x{size[1]}",
        "give a smaller --size (the graph has dynamic height and width unless --static)",
    )
    int8_path = Path(args.onnx).with_suffix(".int8.onnx") if args.int8 else None
    files = prepare_files(  # a file there that flowgru export did not write: refused
        [("--onnx", args.onnx), ("--int8 copy", int8_path), ("--json", args.json)],
        [("--checkpoint", resolve_checkpoint(args.checkpoint))],
        "export",
        args.overwrite,
    )
    try:
        model = load_model(args.checkpoint)
        report = export_onnx(
            model,
            args.onnx,
            width=size[0],
            height=size[1],
            opset=args.opset,
            check=not args.no_check,
            dynamic=not args.static,
        )
        if args.int8:
            from flowgru.apps.export import compare_int8, quantize_int8

            int8 = quantize_int8(args.onnx, int8_path)
            report["int8"] = str(int8)
            diff = report["int8_vs_fp32"] = compare_int8(args.onnx, int8)  # said and recorded
            print(
                f"wrote {int8} (int8 QDQ, calibrated on synthetic frames); its depth differs "
                f"from the float graph's by {100 * diff['depth_median_rel_diff']:.1f} % "
                f"(median; 95th percentile {100 * diff['depth_p95_rel_diff']:.1f} %) on "
                f"{diff['frames']} frames of a synthetic drive"
            )
        report["checkpoint"] = args.checkpoint or "flowgru"
        print(f"wrote {args.onnx} ({report['bytes'] / 1e6:.1f} MB, opset {args.opset})")
        print("inputs:  " + ", ".join(f"{k} {v}" for k, v in report["inputs"].items()))
        print("outputs: " + ", ".join(f"{k} {v}" for k, v in report["outputs"].items()))
        if "max_abs_diff" in report:
            diffs = report["max_abs_diff"]
            print(
                "onnxruntime vs PyTorch, max abs diff: "
                + ", ".join(f"{k} {v:.3g}" for k, v in diffs.items())
            )
        if args.json:
            write_text(args.json, json.dumps(report, indent=2) + "\n")
        sys.stdout.flush()
        return 0
    finally:
        files.record()  # what this run wrote: its re-run may replace it
