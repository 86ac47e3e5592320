"""How the network's efficiency depends on the conv peak it is measured against: each timed
network frame of the streamer (bf16, the full official model by default) follows ``--calls``
calls of the probe conv (the model's largest conv, alone, as ``flowgru bench`` times it), and
the script prints the median over frames of frame FLOP rate / best probe call for the last
1, 3, 6 and ``--calls`` calls before each frame (``flowgru bench``'s ``efficiency_paired`` is
the last-3 figure of a 3-call burst), then the median frame against the best and the median
of all these probe calls (``flowgru bench``'s ``efficiency`` and ``efficiency_median`` take
those two statistics over its rounds' 0.3 s probe windows instead).

    python benchmarks/bench_efficiency.py [--model 1] [--size 960x320] [--frames 30] [--calls 10]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", default="1", help="a width of a random official model")
    parser.add_argument("--size", default="960x320", help="model size WxH")
    parser.add_argument("--frames", type=int, default=30, help="timed network frames")
    parser.add_argument("--calls", type=int, default=10, help="probe calls before each frame")
    parser.add_argument("--precision", default="bf16", choices=["bf16", "fp32"])
    parser.add_argument("--json", default=None, help="write the figures here")
    args = parser.parse_args(argv)
    if args.frames < 1 or args.calls < 1:
        parser.error("--frames and --calls must be at least 1")

    from flowgru.process import setup_process

    setup_process()

    from flowgru.apps.bench import _model, _NetworkCase, paired_efficiency
    from flowgru.apps.perf import ConvProbe, largest_conv, model_flops
    from flowgru.atomic import write_text
    from flowgru.size import parse_size

    try:
        width = float(args.model)
    except ValueError:
        parser.error(f"--model must be a width such as 1 or 0.25, got {args.model!r}")
    size = parse_size(args.size)
    reference = largest_conv(_model(1.0, "official"), *size)
    flops = model_flops(_model(width, "official"), *size)
    probe = ConvProbe(reference, args.precision)
    case = _NetworkCase(width, "official", args.precision, "eager", size, "cpu", 8)
    for _ in range(3):  # warm-up: the first frame starts the sequence
        case.once()
        probe.time_call()
    frames: list[tuple[float, list[float]]] = []
    for _ in range(args.frames):
        calls = [probe.time_call() for _ in range(args.calls)]
        frames.append((case.once() / 1000.0, calls))

    def paired(last: int) -> float:  # flowgru bench's statistic, on the last calls
        rates = [reference.flops / min(calls[-last:]) for _, calls in frames]
        return paired_efficiency(flops, [t for t, _ in frames], rates)

    lasts = sorted({1, min(3, args.calls), min(6, args.calls), args.calls})
    frame_s = statistics.median(t for t, _ in frames)
    every = [c for _, calls in frames for c in calls]
    results = {
        "model": args.model,
        "size": list(size),
        "precision": args.precision,
        "gflop": round(flops / 1e9, 3),
        "ms_per_frame_median": round(1000 * frame_s, 3),
        "paired": {str(n): round(paired(n), 4) for n in lasts},
        "against_best_call": round((flops / frame_s) / (reference.flops / min(every)), 4),
        "against_median_call": round(
            (flops / frame_s) / (reference.flops / statistics.median(every)), 4
        ),
        "probe_calls": len(every),
    }
    print(
        f"width {args.model} @ {args.size} {args.precision}: network "
        f"{results['ms_per_frame_median']:.1f} ms median over {args.frames} frames"
    )
    for n in lasts:
        print(
            f"  against the best of the last {n:2d} probe calls before each frame: "
            f"{100 * results['paired'][str(n)]:.1f} %"
        )
    best, median = results["against_best_call"], results["against_median_call"]
    print(
        f"  against the best of all {len(every)} calls: {100 * best:.1f} %; "
        f"against their median: {100 * median:.1f} %"
    )
    if args.json:
        write_text(args.json, json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
