"""``flowgru bench``: speed of the streaming pipeline against a conv peak measured in the same
run, all in one process and interleaved; what each figure is: ``flowgru.apps.bench``."""

from __future__ import annotations

import argparse

from flowgru.choices import DEFAULT_X264_PRESET, DIS_PRESETS, FLOW_METHODS, X264_PRESETS
from flowgru.model.config import VARIANTS


def register(subparsers, name: str, help_text: str) -> argparse.ArgumentParser:
    p = subparsers.add_parser(name, help=help_text, description=" ".join(__doc__.split()))
    p.add_argument("--size", default="960x320", metavar="WxH", help="model size (960x320)")
    p.add_argument(
        "--width",
        default="1,0.5,0.25",
        metavar="W[,W...]",
        help="channel multipliers to time (default 1,0.5,0.25; 1 = the full official model)",
    )
    p.add_argument("--variant", choices=VARIANTS, default="official")
    p.add_argument("--frames", type=int, default=5, help="timed frames per setting and round (5)")
    p.add_argument("--rounds", type=int, default=2, help="interleaved rounds (2)")
    p.add_argument("--warmup", type=int, default=2, help="untimed frames first (2)")
    p.add_argument(
        "--precision",
        default="auto,fp32",
        metavar="P[,P...]",
        help="fp32, bf16, int8 and/or auto (default auto,fp32: what --precision auto picks "
        "here, and fp32 beside it; all channels-last; bf16 and int8 add their conv peaks)",
    )
    p.add_argument(
        "--backend",
        default="eager,jit",
        metavar="B[,B...]",
        help="PyTorch backends: eager, jit, compile (default eager,jit)",
    )
    p.add_argument(
        "--onnx",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="also time onnxruntime (default: when onnxruntime is installed)",
    )
    p.add_argument("--int8", action="store_true", help="also time onnxruntime int8 (static QDQ)")
    p.add_argument("--flow", choices=FLOW_METHODS, default="dis")
    p.add_argument("--dis-preset", choices=DIS_PRESETS, default="medium")
    p.add_argument(
        "--flow-size",
        default="960x320,1242x375",
        metavar="WxH[,WxH]",
        help="frame sizes for the flow timing (default 960x320 and KITTI's 1242x375)",
    )
    p.add_argument(
        "--stream",
        default="bundled@640x272",
        metavar="M@WxH[,...]",
        help="end-to-end runs: model (bundled = the default checkpoint, a checkpoint file or "
        "name such as an import-tf .safetensors, or a width of a random official model) at a "
        "video size (default bundled@640x272; none: skip)",
    )
    p.add_argument("--stream-frames", type=int, default=200, help="frames per end-to-end run (200)")
    p.add_argument(
        "--stream-segments",
        type=int,
        default=4,
        help="alternating sequential/overlapped segments per end-to-end run (4)",
    )
    p.add_argument(
        "--stream-precision", default="auto", help="precision of the end-to-end runs (auto)"
    )
    p.add_argument(
        "--stream-video-preset",
        choices=X264_PRESETS,
        default=DEFAULT_X264_PRESET,
        help="x264 preset of the end-to-end runs' side-by-side video (as predict's default)",
    )
    p.add_argument(
        "--stream-backend", default="eager", help="backend of the end-to-end runs (eager)"
    )
    p.add_argument("--device", default="auto", metavar="cpu|cuda|auto")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--json", metavar="FILE", help="write the results as JSON")
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace an existing --json file that flowgru bench did not write (default: "
        "refused; its own earlier output is replaced)",
    )
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from flowgru.process import setup_process

    setup_process()  # before torch loads: OpenMP spin bound, freed memory kept for reuse
    from pathlib import Path

    from flowgru.apps.bench import BenchOptions, run_bench
    from flowgru.outputs import prepare_files

    models = (item.rsplit("@", 1)[0] for item in str(args.stream or "").split(","))
    files = prepare_files(  # before minutes of timing: --json writable, not a checkpoint timed
        [("--json", args.json)],  # here, not a file that flowgru bench did not write
        [("--stream checkpoint", m) for m in models if Path(m).is_file()],
        "bench",
        args.overwrite,
    )
    options = BenchOptions(
        size=args.size,
        width=args.width,
        variant=args.variant,
        frames=args.frames,
        rounds=args.rounds,
        warmup=args.warmup,
        precision=args.precision,
        backend=args.backend,
        onnx=args.onnx,
        int8=args.int8,
        flow=args.flow,
        dis_preset=args.dis_preset,
        flow_size=args.flow_size,
        stream=args.stream,
        stream_frames=args.stream_frames,
        stream_segments=args.stream_segments,
        stream_precision=args.stream_precision,
        stream_video_preset=args.stream_video_preset,
        stream_backend=args.stream_backend,
        device=args.device,
        threads=args.threads,
        json=args.json,
        overwrite=args.overwrite,
    )
    try:
        run_bench(options)
    except Exception as exc:  # an allocation that failed past the estimate: one line
        from flowgru.errors import out_of_memory

        detail = out_of_memory(exc)
        if detail is None:
            raise
        from flowgru.errors import FlowGRUError

        raise FlowGRUError(
            f"bench ran out of memory ({detail}); the sizes asked (--size, --flow-size, "
            "--stream) need more than this process may allocate: give smaller ones"
        ) from None
    finally:
        files.record()  # --json written by this run: its re-run may replace it
    return 0
