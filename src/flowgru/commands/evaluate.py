"""``flowgru evaluate``: Eigen accuracy metrics and TDT of any method's depth predictions."""

from __future__ import annotations

import argparse
import sys

from flowgru.choices import BENCHMARKS, CROPS, PROTOCOLS, TDT_FLOWS
from flowgru.commands import add_command
from flowgru.errors import ConfigError

LABEL = "Ours"  # --label: the one method's name in the tables

EPILOG = """\
PRED mirrors the data layout: PRED/DATE/DRIVE/image_0X/NNNNNNNNNN.png (uint16, value x
--png-scale), .npy or float .tif per frame, or one T x H x W array per video at
PRED/DATE/DRIVE/image_0X.npz|.npy (as Video Depth Anything writes; see
flowgru.evaluate.formats). --pred-kind disparity|inverse-depth for relative models.
--align: median-frame (the paper), scale-video / scale-shift-video (least squares in
disparity over each video, as TAE), none (metric models). TAE needs camera poses (synthetic
poses/ or KITTI oxts/); OPW is flow-warped and per-frame normalised (flowgru.evaluate.opw).
Accuracy: pixels min_depth < gt < cap inside the crop; the prediction is resized (bilinear) to
the ground truth's size, median-scaled per frame and clamped to [min_depth, cap]. TDT: the
prediction at t-1 is warped by the backward flow of frame t; --protocol paper: channel-sum
confidence, TDT over all pixels; official: channel mean, TDT over confident pixels, maps
resized to 1242x376 (see flowgru.evaluate.temporal).
Use --cap 50 --min-depth 1 for the paper's 1-50 m rows.
--benchmark scannet-tae|scannet|sintel|bonn|kitti-eigen reads that dataset's own layout and
fixes frames, cap, crop and alignment as the video-depth papers do; --tae-protocol vda and
--opw-protocol nvds reproduce Video Depth Anything's TAE and NVDS's OPW (docs/benchmarks.md).
"""


def register(subparsers, name: str, help_text: str) -> argparse.ArgumentParser:
    p = add_command(subparsers, name, help_text, EPILOG)
    p.add_argument(
        "--pred",
        required=True,
        action="append",
        metavar="[NAME=]PRED",
        help="folder of predictions; repeat as NAME=DIR to compare several methods in one table",
    )
    p.add_argument(
        "--data",
        required=True,
        metavar="ROOT",
        help="KITTI raw, synthetic or Cityscapes root; with --benchmark, that dataset's root",
    )
    p.add_argument(
        "--benchmark",
        choices=BENCHMARKS,
        default=None,
        help="a named video-depth benchmark: fixes the layout of --data, the frames, cap, crop, "
        "alignment and protocols (docs/benchmarks.md)",
    )
    p.add_argument(
        "--sintel-pass",
        choices=("clean", "final"),
        default=None,
        help="Sintel render pass for --benchmark sintel (final)",
    )
    p.add_argument(
        "--split",
        metavar="FILE|NAME",
        default=None,
        help="split file restricting the frames (any Eigen split format), or a shipped split "
        "by name (eigen, eigen-first-frame, eigen-test-drives, eigen-tmpr, ...); default: all",
    )
    p.add_argument(
        "--gt",
        choices=("auto", "annotated", "velodyne"),
        default="auto",
        help="KITTI ground truth: a drive's depth annotations where it has them, else its "
        "projected Velodyne sweeps (auto), or only one of the two",
    )
    p.add_argument("--cap", type=float, default=None, help="maximum depth in metres (80)")
    p.add_argument("--min-depth", type=float, default=None, help="minimum depth in metres (1e-3)")
    p.add_argument("--crop", choices=CROPS, default=None, help="evaluation crop (garg)")
    p.add_argument(
        "--no-median-scaling",
        action="store_true",
        help="do not multiply predictions by median(gt)/median(pred)",
    )
    p.add_argument(
        "--protocol",
        choices=PROTOCOLS,
        default="paper",
        help="TDT as in the paper (eqs. 14-15) or as in the authors' script",
    )
    p.add_argument(
        "--tdt-flow",
        default="farneback",
        metavar="farneback|dis|gt|DIR",
        help="flow for TDT: farneback (default), dis, gt (synthetic flow_gt) or a folder of "
        ".flo files laid out like PRED",
    )
    p.add_argument("--no-tdt", action="store_true", help="accuracy only, skip TDT, TAE, OPW")
    p.add_argument(
        "--pred-kind",
        choices=("depth", "disparity", "inverse-depth"),
        default="depth",
        help="what the predictions hold (relative models output disparity)",
    )
    p.add_argument("--png-scale", type=float, default=256.0, help="PNG value per unit (256)")
    p.add_argument(
        "--align",
        choices=("median-frame", "scale-video", "scale-shift-video", "vda-clip", "none"),
        default=None,
        help="how predictions are scaled to the ground truth",
    )
    tae = p.add_mutually_exclusive_group()
    tae.add_argument(
        "--tae",
        dest="tae",
        action="store_const",
        const="on",
        default="auto",
        help="require TAE (fail without poses); default: where poses exist",
    )
    tae.add_argument("--no-tae", dest="tae", action="store_const", const="off", help="skip TAE")
    p.add_argument("--no-opw", action="store_true", help="skip OPW")
    p.add_argument(
        "--tae-protocol",
        choices=("flowgru", "vda"),
        default="flowgru",
        help="TAE as defined here (flowgru) or as Video Depth Anything's release (vda: x100, "
        "one scale+shift per clip, crop 8/8/11/11, K unshifted); docs/evaluation.md",
    )
    p.add_argument(
        "--opw-protocol",
        choices=("flowgru", "nvds"),
        default="flowgru",
        help="OPW as defined here (flowgru) or as NVDS's release (nvds: x10, sum over pairs / "
        "N frames, on the raw disparity; the flow is --tdt-flow)",
    )
    p.add_argument(
        "--tdt-raw-without-gt",
        action="store_true",
        help="for TDT, use frames without ground truth raw instead of giving them the median "
        "ratio of the other frame of their pair",
    )
    p.add_argument("--label", default=LABEL, help="method name in the tables (one --pred)")
    p.add_argument(
        "--allow-missing",
        action="store_true",
        help="skip ground-truth frames without a prediction instead of failing",
    )
    p.add_argument("--out", metavar="FILE.json", help="write the metrics JSON")
    p.add_argument("--per-frame", metavar="FILE.csv", help="write per-frame metrics")
    p.add_argument("--plot", metavar="FILE.png", help="plot TDT over time per sequence")
    p.add_argument("--table", metavar="FILE.md", help="write the Markdown tables")
    p.add_argument(
        "--csv",
        metavar="FILE.csv",
        help="write the methods x metrics table as CSV (with one or several --pred)",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace an existing output file that flowgru evaluate did not write (default: "
        "refused; its own earlier outputs are replaced)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
    return p


def _report_skipped(summary: dict) -> None:
    """With --allow-missing, say on stderr how much was scored and how much was skipped."""
    settings = summary.get("settings", {})
    missing = settings.get("missing_predictions", 0)
    absent = settings.get("absent_split_entries", 0)
    if missing or absent:
        print(
            f"flowgru evaluate: scored {summary.get('frames', 0)} frame(s) "
            f"({summary.get('tdt_frames', 0)} for TDT); skipped {missing} frame(s) without "
            f"a prediction and {absent} split entr{'y' if absent == 1 else 'ies'} absent "
            "from the data",
            file=sys.stderr,
        )


def run(args: argparse.Namespace) -> int:
    from flowgru.numbers import MAX_METRES, check_number, check_png_scale
    from flowgru.outputs import prepare_files

    check_number(args.cap, "--cap", low=0, low_open=True, high=MAX_METRES, optional=True)
    check_number(args.min_depth, "--min-depth", low=0, high=MAX_METRES, optional=True)
    check_png_scale(args.png_scale, "--png-scale")
    if len(args.pred) > 1 and args.label != LABEL:
        raise ConfigError(
            f"--label names the only --pred, but {len(args.pred)} are given: name each one "
            "with --pred NAME=DIR"
        )
    if args.gt != "auto" and args.benchmark is not None:
        raise ConfigError(f"--benchmark {args.benchmark} fixes its ground truth: drop --gt")
    if args.sintel_pass is not None and args.benchmark != "sintel":
        raise ConfigError(f"--sintel-pass {args.sintel_pass} is for --benchmark sintel only")
    methods = _methods(args.pred, args.label)
    if len(methods) > 1 and (args.per_frame or args.plot):
        raise ConfigError("--per-frame and --plot take one --pred; drop them to compare methods")
    outputs = [("--out", args.out), ("--per-frame", args.per_frame), ("--plot", args.plot)]
    outputs += [("--csv", args.csv)]
    tdt_dir = None if args.tdt_flow in TDT_FLOWS else args.tdt_flow
    inputs = [("--pred", d) for _, d in methods]
    inputs += [("--data", args.data), ("--split", args.split)]
    files = prepare_files(  # a file there that flowgru evaluate did not write: refused
        outputs + [("--table", args.table)],
        inputs + [("--tdt-flow", tdt_dir)],
        "evaluate",
        args.overwrite,
    )
    try:
        return _compare(args, methods) if len(methods) > 1 else _one(args, methods)
    finally:
        files.record()  # what this run wrote: its re-run may replace it


def _one(args: argparse.Namespace, methods: list[tuple[str, str]]) -> int:
    from flowgru.atomic import write_text
    from flowgru.evaluate import report
    from flowgru.evaluate.runner import evaluate_detailed

    ((label, pred),) = methods
    args.label = label
    result = evaluate_detailed(pred, args.data, _settings(args), progress=_progress(args))
    summary = result.summary
    _report_skipped(summary)
    if args.out:
        report.write_json(args.out, summary)
    if args.per_frame:
        report.write_per_frame_csv(args.per_frame, result.records)
    if args.plot:
        report.plot_tdt(args.plot, result.records, label=args.label)
    table = report.markdown_report(summary, label=args.label)
    if args.table:
        write_text(args.table, table)
    if args.csv:
        write_text(args.csv, report.comparison_csv([(args.label, summary)]))
    sys.stdout.write(table)
    return 0


def _methods(preds: list[str], label: str) -> list[tuple[str, str]]:
    """``(name, folder)`` of each ``--pred``: ``NAME=DIR``, or a folder (named ``--label`` when
    it is the only one, else by its own name). Two methods with one name are an error."""
    from pathlib import Path

    out = []
    for value in preds:
        name, sep, folder = value.partition("=")
        if sep and name and "/" not in name and Path(value).is_dir() and Path(folder).is_dir():
            raise ConfigError(
                f"--pred {value}: both a folder of that name and NAME=DIR ({name}: {folder}) "
                f"exist; give ./{value} for the folder or rename it"
            )
        if not sep or not name or "/" in name or Path(value).is_dir():
            name, folder = (label if len(preds) == 1 else Path(value).name), value
        out.append((name, folder))
    names = [n for n, _ in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ConfigError(f"--pred: method name {dup[0]!r} given twice; use NAME=DIR")
    return out


def _compare(args: argparse.Namespace, methods: list[tuple[str, str]]) -> int:
    """Several methods under one set of settings: one table (Markdown, CSV), and with
    ``--out`` a JSON ``{"methods": {NAME: metrics JSON}}``."""
    from flowgru.atomic import write_text
    from flowgru.evaluate import report
    from flowgru.evaluate.runner import evaluate_detailed

    results = []
    for name, pred in methods:
        args.label = name
        result = evaluate_detailed(pred, args.data, _settings(args), progress=_progress(args))
        summary = result.summary
        _report_skipped(summary)
        results.append((name, summary))
    counts = {name: summary.get("frames") for name, summary in results}
    if len(set(counts.values())) > 1:  # ranked in one table: say they are not like for like
        print(
            "flowgru evaluate: warning: the methods are scored on different frames ("
            + ", ".join(f"{name}: {n}" for name, n in counts.items())
            + "; --allow-missing skipped the others): their rows compare unlike sets",
            file=sys.stderr,
        )
    if args.out:
        report.write_json(args.out, {"methods": dict(results)})
    table = report.comparison_markdown(results)
    if args.table:
        write_text(args.table, table)
    if args.csv:
        write_text(args.csv, report.comparison_csv(results))
    sys.stdout.write(table)
    return 0


def _progress(args: argparse.Namespace) -> bool:
    return not args.quiet and sys.stderr.isatty()


def _settings(args: argparse.Namespace):
    """The ``EvalSettings`` of the command line (a benchmark's fixed ones merged); an option
    left unset takes the ``EvalSettings`` default."""
    from flowgru.errors import ConfigError
    from flowgru.evaluate.settings import EvalSettings

    if args.no_median_scaling and args.align not in (None, "none"):  # it overrode --align
        raise ConfigError(
            f"--no-median-scaling means --align none, but --align {args.align} asks for a "
            "scaling: give one of the two"
        )
    if args.no_tdt:  # accuracy only: a temporal metric asked for beside it is a contradiction
        asked = [
            flag
            for flag, on in (
                ("--tae", args.tae == "on"),
                ("--tae-protocol vda", args.tae_protocol == "vda"),
                ("--opw-protocol nvds", args.opw_protocol == "nvds"),
                ("--tdt-raw-without-gt", args.tdt_raw_without_gt),
                (f"--tdt-flow {args.tdt_flow}", args.tdt_flow != "farneback"),
            )
            if on
        ]
        if asked:
            raise ConfigError(
                f"--no-tdt scores accuracy only (no TDT, TAE or OPW), but {asked[0]} is a "
                "setting of a temporal metric: drop one of them"
            )
    fixed = dict(
        split=args.split,
        cap=args.cap,
        min_depth=args.min_depth,
        crop=args.crop,
        align="none" if args.no_median_scaling else args.align,
    )
    rest = dict(
        median_scaling=not args.no_median_scaling,
        protocol=args.protocol,
        tdt_flow=args.tdt_flow,
        tdt=not args.no_tdt,
        tdt_borrow_scale=not args.tdt_raw_without_gt,
        allow_missing=args.allow_missing,
        label=args.label,
        pred_kind=args.pred_kind,
        png_scale=args.png_scale,
        tae=args.tae,
        opw=not args.no_opw,
        tae_protocol=args.tae_protocol,
        opw_protocol=args.opw_protocol,
    )
    if args.benchmark is not None:
        from flowgru.evaluate.benchmarks import benchmark_settings

        user = {**fixed, **rest, "sintel_pass": args.sintel_pass}
        user["tdt"] = False if args.no_tdt else None
        user["opw"] = False if args.no_opw else None
        user["tae_protocol"] = None if args.tae_protocol == "flowgru" else args.tae_protocol
        user["opw_protocol"] = None if args.opw_protocol == "flowgru" else args.opw_protocol
        return EvalSettings(**benchmark_settings(args.benchmark, **user))
    out = {**rest, **fixed, "ground_truth": args.gt}
    return EvalSettings(**{k: v for k, v in out.items() if v is not None})
