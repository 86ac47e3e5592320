"""Accuracy of the fast paths on synthetic eval drives: Abs Rel of bf16 (PyTorch autocast),
PyTorch int8 (the AMX-INT8 encoder, ``flowgru.fast.int8``), onnxruntime fp32 and onnxruntime
int8 (static QDQ, ``flowgru.apps.export.quantize_int8``) against PyTorch fp32, for the
bundled model, with each path's network ms per frame.

Drives are rendered in memory (the ``flowgru synth`` renderer, seeds ``--seed``…); every path
sees the same frames and the same DIS flows (``DepthStreamer.prepare``). Abs Rel is
median-scaled, Garg crop, capped at 80 m (``flowgru.evaluate.accuracy.frame_accuracy``).

    python benchmarks/bench_int8.py [--drives 3] [--frames 10] [--size 384x128] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def drives(count: int, frames: int, width: int, height: int, seed: int):
    from flowgru.data.synthetic import render
    from flowgru.data.synthetic.scene import build_scene

    cam = render.PinholeGrid(render.Intrinsics.kitti(width, height))
    for s in range(seed, seed + count):
        scene = build_scene(s, frames)
        hits = [render.cast_camera(scene, cam, f) for f in range(frames)]
        rgbs = [np.ascontiguousarray(render.shade(scene, cam, h)) for h in hits]
        gts = [np.where(np.isfinite(h["t"]), h["t"], 0.0).astype(np.float32) for h in hits]
        yield rgbs, gts


def main() -> int:
    from flowgru.process import setup_process

    setup_process()
    from flowgru.apps.export import OUTPUT_NAMES, export_onnx, onnx_session, quantize_int8
    from flowgru.data.synthetic.frames import synthetic_frames
    from flowgru.engine.streamer import DepthStreamer
    from flowgru.evaluate.accuracy import frame_accuracy
    from flowgru.fast.int8 import calibration_sequence, int8_copy
    from flowgru.size import parse_size
    from flowgru.weights import load_model

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--drives", type=int, default=3)
    p.add_argument("--frames", type=int, default=10)
    p.add_argument("--size", default="384x128")
    p.add_argument("--seed", type=int, default=100)
    p.add_argument(
        "--calibration",
        choices=("drive", "pan"),
        default="drive",
        help="int8 calibration frames: a synthetic drive not evaluated (seed - 1; default) or "
        "a random-texture pan",
    )
    p.add_argument("--json", default=None)
    args = p.parse_args()
    width, height = parse_size(args.size)

    data = list(drives(args.drives, args.frames, width, height, args.seed))
    model = load_model(None)
    prep = DepthStreamer(load_model(None), precision="fp32")
    prepared = []
    for rgbs, _ in data:
        prep.reset()
        prepared.append([prep.prepare(rgb) for rgb in rgbs])

    tmp = tempfile.TemporaryDirectory()
    fp32_onnx = Path(tmp.name, "step.onnx")
    export_onnx(model, fp32_onnx, width=width, height=height, check=False)
    calibration = None  # quantize_int8's default: a synthetic drive, seed 99
    if args.calibration == "pan":
        calibration = list(synthetic_frames(8, width, height, seed=5))
    elif args.seed - 1 != 99:
        calibration = next(drives(1, 8, width, height, args.seed - 1))[0]
    int8_onnx = quantize_int8(fp32_onnx, Path(tmp.name, "step.int8.onnx"), calibration)

    def torch_path(precision: str):
        streamer = DepthStreamer(load_model(None), precision=precision)
        if precision == "int8" and calibration is not None:  # the frames ORT calibrates on
            streamer.net = int8_copy(streamer.model, calibration_sequence(calibration))

        def run(sequence):
            streamer.reset()
            for item in sequence:
                t0 = time.perf_counter()
                depth = streamer.infer(item)
                yield depth, time.perf_counter() - t0

        return run

    def onnx_path(path: Path):
        session = onnx_session(path)
        channels = model.state_shape(1, height, width)[1]

        def run(sequence):
            prev, state = None, np.zeros((1, channels, -(-height // 4), -(-width // 4)), np.float32)
            for item in sequence:
                t0 = time.perf_counter()
                frame = np.ascontiguousarray(item.small.transpose(2, 0, 1)[None], np.float32)
                frame /= 255.0
                flow = (
                    np.zeros((1, 2, height, width), np.float32)
                    if item.flow is None
                    else np.ascontiguousarray(item.flow.transpose(2, 0, 1)[None])
                )
                feed = {
                    "frame": frame,
                    "prev_frame": frame if prev is None else prev,
                    "flow": flow,
                    "state": state,
                }
                depth, state = session.run(OUTPUT_NAMES, feed)
                prev = frame
                yield np.maximum(depth[0, 0], 1e-3), time.perf_counter() - t0

        return run

    paths = {
        "pytorch fp32": torch_path("fp32"),
        "pytorch bf16": torch_path("bf16"),
        "pytorch int8 (oneDNN)": torch_path("int8"),
        "onnxruntime fp32": onnx_path(fp32_onnx),
        "onnxruntime int8": onnx_path(int8_onnx),
    }
    results = {}
    for name, run in paths.items():
        values, times = [], []
        for sequence, (_, gts) in zip(prepared, data):
            for (depth, seconds), gt in zip(run(sequence), gts):
                values.append(frame_accuracy(depth, gt)["abs_rel"])
                times.append(seconds)
        results[name] = {
            "abs_rel": float(np.mean(values)),
            "ms_per_frame_median": 1000 * statistics.median(times[1:]),
        }
    ref = results["pytorch fp32"]["abs_rel"]
    print(
        f"bundled model, {args.drives} synthetic drives x {args.frames} frames at "
        f"{width}x{height} (seeds {args.seed}..), int8 calibrated on the {args.calibration}:"
    )
    for name, r in results.items():
        r["abs_rel_change"] = (r["abs_rel"] - ref) / ref
        print(
            f"  {name:21s} Abs Rel {r['abs_rel']:.4f} ({100 * r['abs_rel_change']:+.2f} % vs "
            f"fp32), network {r['ms_per_frame_median']:.1f} ms/frame"
        )
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
