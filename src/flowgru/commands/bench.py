"""``flowgru bench``: speed of the streaming pipeline against a conv peak measured in the same run.

All in one process, interleaved (every round times each setting once, so a change of load on a
shared machine hits all of them alike):

* ``peak``: a reference TFLOP/s of the model's own largest convolution (the full model at
  ``--size``), bf16 and fp32, channels-last, timed alone;
* ``network``: ms per frame of the streamer's network stage (frame to tensor, ``model.step``
  with the state carried, depth back to NumPy) for each width × precision × backend, on frames
  already at the model size; ``onnxruntime`` rows run the exported step graph (fp32, and int8
  with ``--int8``); ``efficiency`` = model FLOPs / time / the peak of the row's precision;
* ``flow``: the backward-flow backend per frame;
* ``stream``: end to end, as ``flowgru predict VIDEO`` runs it (H.264 decoding, DIS flow,
  network, PNG + side-by-side video writing) over ``--stream-frames`` frames of a random-texture
  pan encoded first, sequential and overlapped in alternating segments; ``fps_end_to_end`` and
  ms per stage (with overlap the stages run at once: their sum exceeds the wall time).

Warm-up frames are not timed. Memory over long streams: ``benchmarks/bench_memory.py``.
"""

from __future__ import annotations

import argparse

from flowgru.choices import DIS_PRESETS, FLOW_METHODS
from flowgru.model.config import VARIANTS


def register(subparsers, name: str, help_text: str) -> argparse.ArgumentParser:
    p = subparsers.add_parser(name, help=help_text, description=__doc__.splitlines()[0])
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
        default="fp32,bf16",
        metavar="P[,P...]",
        help="fp32, bf16 and/or auto (default fp32,bf16; all channels-last)",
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
        "--stream-backend", default="eager", help="backend of the end-to-end runs (eager)"
    )
    p.add_argument("--device", default="auto", metavar="cpu|cuda|auto")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--json", metavar="FILE", help="write the results as JSON")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from flowgru.infer.omp import prefer_passive_wait

    prefer_passive_wait()  # before torch loads: no spinning OpenMP workers on shared cores
    from flowgru.infer.bench import run_bench

    run_bench(args)
    return 0
