"""What the bf16 inference copy (flowgru.fast.fuse) buys: the network stage of a streamer
with the fused copy against the same streamer running autocast on the model itself (and fp32),
interleaved in one process, on the same prepared frames.

Prints ms per frame (median and best) per path and the plain / fused ratio; the outputs of
the two bf16 paths are checked to be identical first.

    python benchmarks/bench_fusion.py [--model bundled|WIDTH] [--size 640x272] [--rounds 5]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", default="bundled", help="bundled, or a width of a random model")
    parser.add_argument("--size", default="640x272", help="frame (= model) size WxH")
    parser.add_argument("--frames", type=int, default=5, help="timed frames per path and round")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--json", default=None, help="write the figures here")
    args = parser.parse_args(argv)

    from flowgru.process import setup_process

    setup_process()
    import numpy as np
    import torch

    from flowgru.apps.bench import bench_model
    from flowgru.data.synthetic.frames import synthetic_frames
    from flowgru.engine.streamer import DepthStreamer
    from flowgru.size import parse_size

    width, height = parse_size(args.size)
    model = bench_model(args.model)
    paths = {
        "bf16 fused copy": DepthStreamer(model, precision="bf16"),
        "bf16 autocast on the model": DepthStreamer(model, precision="bf16"),
        "fp32": DepthStreamer(model, precision="fp32"),
    }
    paths["bf16 autocast on the model"].net = paths["bf16 autocast on the model"].model
    frames = list(synthetic_frames(args.frames + 3, width, height, seed=1))
    prepared, outputs = {}, {}
    for name, streamer in paths.items():
        prepared[name] = [streamer.prepare(f) for f in frames]
        outputs[name] = [streamer.infer(p) for p in prepared[name][:3]]  # warm-up and check
    fused_out, plain_out = outputs["bf16 fused copy"], outputs["bf16 autocast on the model"]
    same = all(np.array_equal(a, b) for a, b in zip(fused_out, plain_out))
    samples: dict[str, list[float]] = {name: [] for name in paths}
    for _ in range(args.rounds):
        for name, streamer in paths.items():
            for item in prepared[name][3:]:
                t0 = time.perf_counter()
                streamer.infer(item)
                samples[name].append(1000.0 * (time.perf_counter() - t0))
    rows = {
        name: {"ms_median": statistics.median(v), "ms_min": min(v)} for name, v in samples.items()
    }
    plain, fused = rows["bf16 autocast on the model"], rows["bf16 fused copy"]
    result = {
        "model": args.model,
        "size": [width, height],
        "threads": torch.get_num_threads(),
        "gomp_spincount": os.environ.get("GOMP_SPINCOUNT"),
        "bit_identical": same,
        "paths": rows,
        "speedup_median": plain["ms_median"] / fused["ms_median"],
        "speedup_min": plain["ms_min"] / fused["ms_min"],
    }
    threads = torch.get_num_threads()
    print(f"{args.model} @ {width}x{height}, {threads} threads, {args.rounds} rounds")
    for name, row in rows.items():
        print(f"  {name:28s} {row['ms_median']:7.1f} ms median, {row['ms_min']:7.1f} ms best")
    print(
        f"  fused copy: {result['speedup_median']:.2f}x (median), {result['speedup_min']:.2f}x "
        f"(best) faster than autocast on the model; outputs identical: {same}"
    )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
