"""``flowgru demo``: the main job on the embedded default, with no data or download.

It renders a synthetic drive with a seed no bundled model was trained on, streams it through
the bundled per-frame and FlowGRU models, and writes into ``--out``:

- ``demo.mp4``: input | per-frame | FlowGRU | ground truth, one colour scale for all panels;
- ``tdt.png``: TDT over time for both models and for the true depth (the paper's Fig. 5; the
  true depth's TDT is the scene's own motion along the trajectories), with the GT flow;
- ``metrics.md`` / ``metrics.json``: the paper's Tables II and III, the same three rows;
- ``data/`` (the drive, KITTI layout) and ``pred/NAME/`` (depth PNGs, metres × 256).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from flowgru.choices import FLOW_METHODS


def register(subparsers, name: str, help_text: str) -> argparse.ArgumentParser:
    p = subparsers.add_parser(name, help=help_text, description=__doc__.split("\n\n")[1])
    p.add_argument("--out", type=Path, default=Path("flowgru_demo"), help="output folder")
    p.add_argument("--seed", type=int, default=4242, help="seed of the drive (unseen)")
    p.add_argument("--frames", type=int, default=60, help="frames of the drive")
    p.add_argument(  # checked by the parser, before the drive is rendered
        "--flow", default="dis", choices=FLOW_METHODS, help="flow the models see (default dis)"
    )
    p.add_argument(
        "--device",
        default="cpu",
        metavar="cpu|cuda|auto",
        help="torch device of the two models (default cpu: the demo's numbers as documented)",
    )
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from flowgru.process import setup_process

    setup_process(openmp=False)  # freed memory kept: a step reuses the step before's blocks
    from flowgru.data.groundtruth import check_not_a_data_root
    from flowgru.engine.streamer import resolve_device
    from flowgru.numbers import check_number
    from flowgru.outputs import demo_folder
    from flowgru.weights import bundled_models

    check_number(args.frames, "--frames", low=2, high=100000, integer=True)  # TDT needs pairs
    check_number(args.seed, "--seed", low=0, integer=True)
    resolve_device(args.device)  # a device that is not there: refused before any work
    start = time.perf_counter()
    out: Path = args.out
    check_not_a_data_root(out)
    owned = demo_folder(
        out, bundled_models().values()
    )  # refuses a foreign metrics.json, pred/, ... before any work
    try:
        return _run(args, out, start)
    except BaseException:
        owned.rollback()
        raise


def _run(args: argparse.Namespace, out: Path, start: float) -> int:
    from flowgru.apps import demo

    models = {label: demo.bundled(name) for label, name in demo.MODELS}
    roots = {label: out / "pred" / name for label, name in demo.MODELS}
    roots[demo.GROUND_TRUTH] = out / "pred" / "ground_truth"
    size = next(iter(models.values()))[1]
    print(
        f"rendering synthetic drive (seed {args.seed}, {args.frames} frames, {size[0]}x{size[1]})"
    )
    seq = demo.render_drive(out / "data", args.seed, args.frames, size)
    print("streaming the drive through the bundled models")
    for label, (model, model_size) in models.items():
        demo.predict_sequence(
            model, model_size, seq, roots[label], flow=args.flow, device=args.device
        )
    demo.write_ground_truth(seq, roots[demo.GROUND_TRUTH])
    demo.write_video(out / "demo.mp4", seq, roots)
    print("scoring (Eigen metrics, TDT with the ground-truth flow)")
    table = demo.score(out, seq, roots, args.seed)
    print("\n" + table)
    print(f"done in {time.perf_counter() - start:.0f} s:")
    for name in ("demo.mp4", "tdt.png", "metrics.md", "metrics.json", "pred", "data"):
        print(f"  {out / name}")
    return 0
