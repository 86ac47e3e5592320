"""Training throughput and memory of the small CPU config.

Prints, in one run: training frames per second (frames of clips through forward, loss,
backward and Adam step) and samples (clips) per second for ``synthetic_cpu_small`` at fp32
and bf16, the bf16 / fp32 speed ratio, the two loss curves side by side (same seed, same
clips: bf16 should match fp32 within noise), and the peak resident
memory of K = 1 against K = 4 truncated BPTT. Each figure comes from its own subprocess, so
peaks do not mix. The clips are the in-memory toy clips at the config's crop size and clip
length (the synthetic drives' loading cost is left out; set ``--data synthetic`` to use
``data.root`` from the config instead).

    python benchmarks/bench_train.py [--steps 6] [--threads 2] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time


def one(precision: str, bptt: int, steps: int, data: str, clip: int | None) -> dict:
    import torch

    from flowgru.train.config import load_config
    from flowgru.train.loop import train

    overrides = [
        f"train.precision={precision}",
        f"train.bptt={bptt}",
        f"train.max_steps={steps + 1}",
        "train.progress=false",
        "train.tensorboard=false",
        "train.log_every=1",
        "train.ckpt_every=100000",
        "val.root=null",
        "train.epochs=1000",
    ]
    if data == "toy":
        overrides += ["data.kind=toy", "data.workers=0", "data.samples=64"]
    if clip is not None:
        overrides += [f"data.clip_length={clip}", f"data.chunk_size={max(clip, 10)}"]
    cfg = load_config("synthetic_cpu_small", overrides)
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        train(cfg, out)
        wall = time.perf_counter() - t0
        with open(os.path.join(out, "log.jsonl"), encoding="utf-8") as f:
            records = [json.loads(line) for line in f if '"train"' in line]
    fps = [r["frames_per_s"] for r in records[1:]]  # step 1 warms up
    clip = cfg.data.clip_length
    return {
        "samples_per_s": sum(fps) / len(fps) / clip,
        "loss": [r.get("total") for r in records],
        "precision": precision,
        "bptt": bptt,
        "threads": torch.get_num_threads(),
        "crop": cfg.data.crop,
        "clip_length": cfg.data.clip_length,
        "batch_size": cfg.train.batch_size,
        "width": cfg.model.width,
        "frames_per_s": sum(fps) / len(fps),
        "s_per_step": cfg.data.clip_length * cfg.train.batch_size / (sum(fps) / len(fps)),
        "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "wall_s": wall,
    }


def main() -> int:
    from flowgru.process import setup_process

    setup_process()  # in each process (main() runs in the subprocesses, which inherit the spin)

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=4, help="timed steps per measurement")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--data", choices=["toy", "synthetic"], default="toy")
    p.add_argument("--json", default=None)
    p.add_argument("--one", nargs=2, metavar=("PRECISION", "BPTT"), help=argparse.SUPPRESS)
    p.add_argument("--clip", type=int, default=None, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.one:
        print(json.dumps(one(args.one[0], int(args.one[1]), args.steps, args.data, args.clip)))
        return 0
    env = dict(os.environ, OMP_NUM_THREADS=str(args.threads))
    runs = [("fp32", 1, None), ("bf16", 1, None), ("fp32", 4, 4), ("fp32", 1, 4)]
    results = []
    for precision, bptt, clip in runs:
        cmd = [
            sys.executable,
            __file__,
            "--one",
            precision,
            str(bptt),
            "--steps",
            str(args.steps),
            "--data",
            args.data,
        ]
        if clip:
            cmd += ["--clip", str(clip)]
        out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True).stdout
        results.append(json.loads(out.strip().splitlines()[-1]))
    fp32, bf16, k4, k1 = results
    print(
        f"synthetic_cpu_small: width {fp32['width']}, crop {fp32['crop']}, clips of "
        f"{fp32['clip_length']}, batch {fp32['batch_size']}, {fp32['threads']} threads"
    )
    for r in (fp32, bf16):
        print(
            f"  train {r['precision']}: {r['frames_per_s']:.2f} frames/s, "
            f"{r['samples_per_s']:.3f} samples/s "
            f"({r['s_per_step']:.2f} s per step of {r['clip_length']}x{r['batch_size']} frames)"
        )
    print(f"  bf16 / fp32 speed: {bf16['frames_per_s'] / fp32['frames_per_s']:.2f}x")
    pairs = [(a, b) for a, b in zip(fp32["loss"], bf16["loss"]) if a is not None and b is not None]
    if pairs:
        print("  loss per step, fp32 vs bf16: " + ", ".join(f"{a:.4f}/{b:.4f}" for a, b in pairs))
        worst = max(abs(a - b) / abs(a) for a, b in pairs if a)
        print(f"  largest relative loss difference: {100 * worst:.2f} %")
    print(
        f"  peak RSS over 4-frame clips: K=1 {k1['peak_rss_mib']:.0f} MiB, "
        f"K=4 {k4['peak_rss_mib']:.0f} MiB"
    )
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(results, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
