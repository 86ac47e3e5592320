"""``flowgru bench``: network and flow milliseconds per frame of the streaming pipeline.

The network figure is the ``DepthStreamer`` network stage (frame to tensor, ``model.step``
under ``inference_mode`` with the state carried, depth back to NumPy) on frames already at the
model size, for each width and precision (``bf16`` runs in autocast with channels-last
weights). The flow figure is the backward-flow backend on the same frames. Warm-up frames are
not timed. Memory over long streams: ``benchmarks/bench_memory.py``.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from typing import Any


def register(subparsers, name: str, help_text: str) -> argparse.ArgumentParser:
    p = subparsers.add_parser(name, help=help_text, description=__doc__.splitlines()[0])
    p.add_argument("--size", default="960x320", metavar="WxH", help="model size (960x320)")
    p.add_argument(
        "--width",
        default="1,0.5,0.25",
        metavar="W[,W...]",
        help="channel multipliers to time (default 1,0.5,0.25; 1 = the full official model)",
    )
    p.add_argument("--variant", choices=("official", "paper"), default="official")
    p.add_argument("--frames", type=int, default=5, help="timed frames per setting (5)")
    p.add_argument("--warmup", type=int, default=2, help="untimed frames first (2)")
    p.add_argument(
        "--precision",
        default="fp32,bf16",
        metavar="P[,P...]",
        help="fp32 and/or bf16 (bf16 with channels-last), default both",
    )
    p.add_argument("--flow", choices=("dis", "farneback"), default="dis")
    p.add_argument("--dis-preset", choices=("ultrafast", "fast", "medium"), default="medium")
    p.add_argument(
        "--flow-size",
        default="960x320,1242x375",
        metavar="WxH[,WxH]",
        help="frame sizes for the flow timing (default 960x320 and KITTI's 1242x375)",
    )
    p.add_argument("--device", default="auto", metavar="cpu|cuda|auto")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--json", metavar="FILE", help="write the results as JSON")
    p.set_defaults(func=run)
    return p


def _list(text: str, kind, what: str) -> list:
    from flowgru.errors import ConfigError

    try:
        values = [kind(t) for t in str(text).replace(" ", "").split(",") if t]
    except ValueError:
        raise ConfigError(f"{what}: bad list {text!r}") from None
    if not values:
        raise ConfigError(f"{what} is empty")
    return values


def time_network(
    width: float,
    size: tuple[int, int],
    precision: str,
    frames: int = 5,
    warmup: int = 2,
    device: str = "cpu",
    variant: str = "official",
) -> dict[str, Any]:
    """ms per frame of the streamer's network stage for a randomly initialised model."""
    import torch

    from flowgru.infer.stream import DepthStreamer, synthetic_frames
    from flowgru.model import FlowGRU, ModelConfig

    torch.manual_seed(0)
    model = FlowGRU(ModelConfig(variant=variant, width=width))
    params = sum(p.numel() for p in model.parameters())
    streamer = DepthStreamer(model, flow="dis", size=None, precision=precision, device=device)
    samples = []
    for i, rgb in enumerate(synthetic_frames(warmup + frames, *size, seed=1)):
        before = streamer.times.network_s
        streamer(rgb)
        if i >= warmup:
            samples.append(1000.0 * (streamer.times.network_s - before))
    return {
        "width": width,
        "variant": variant,
        "params": params,
        "precision": precision,
        "channels_last": streamer.channels_last,
        "size": list(size),
        "frames": frames,
        "ms_per_frame": round(statistics.fmean(samples), 3),
        "ms_per_frame_median": round(statistics.median(samples), 3),
        "ms_per_frame_min": round(min(samples), 3),
    }


def time_flow(
    size: tuple[int, int], method: str, params: dict, frames: int = 5, warmup: int = 1
) -> dict[str, Any]:
    from flowgru.flow.backends import get_backend
    from flowgru.infer.stream import synthetic_frames

    backend = get_backend(method, **params)
    samples, prev = [], None
    for i, rgb in enumerate(synthetic_frames(warmup + frames + 1, *size, seed=2)):
        if prev is not None:
            t0 = time.perf_counter()
            backend(prev, rgb)
            if i > warmup:
                samples.append(1000.0 * (time.perf_counter() - t0))
        prev = rgb
    return {
        "method": method,
        **params,
        "size": list(size),
        "frames": len(samples),
        "ms_per_frame": round(statistics.fmean(samples), 3),
        "ms_per_frame_median": round(statistics.median(samples), 3),
    }


def run(args: argparse.Namespace) -> int:
    import torch

    from flowgru.atomic import write_text
    from flowgru.errors import ConfigError
    from flowgru.infer.stream import PRECISIONS, parse_size, resolve_device

    size = parse_size(args.size)
    if size is None:
        raise ConfigError("bench needs --size WxH")
    widths = _list(args.width, float, "--width")
    precisions = _list(args.precision, str, "--precision")
    for p in precisions:
        if p not in PRECISIONS:
            raise ConfigError(f"--precision: {p!r} is not one of {PRECISIONS}")
    flow_sizes = [parse_size(s) for s in _list(args.flow_size, str, "--flow-size")]
    if args.frames < 1 or args.warmup < 0:
        raise ConfigError("--frames must be >= 1 and --warmup >= 0")
    if args.threads:
        torch.set_num_threads(args.threads)
    device = resolve_device(args.device)

    results: dict[str, Any] = {
        "device": str(device),
        "device_name": torch.cuda.get_device_name(device)
        if device.type == "cuda"
        else platform.processor() or platform.machine(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "network": [],
        "flow": [],
    }
    print(f"network, {size[0]}x{size[1]}, {device} ({torch.get_num_threads()} threads):")
    for width in widths:
        row = []
        for precision in precisions:
            r = time_network(
                width, size, precision, args.frames, args.warmup, str(device), args.variant
            )
            results["network"].append(r)
            label = precision + ("+channels_last" if r["channels_last"] else "")
            row.append(f"{label} {r['ms_per_frame']:.1f} ms")
        print(f"  width {width:g} ({results['network'][-1]['params']:,} params): " + ", ".join(row))
        sys.stdout.flush()
    flow_params = {"preset": args.dis_preset} if args.flow == "dis" else {}
    for flow_size in flow_sizes:
        r = time_flow(flow_size, args.flow, flow_params, frames=args.frames)
        results["flow"].append(r)
        print(f"flow {args.flow} {flow_size[0]}x{flow_size[1]}: {r['ms_per_frame']:.1f} ms/frame")
    if args.json:
        write_text(args.json, json.dumps(results, indent=2) + "\n")
    return 0
