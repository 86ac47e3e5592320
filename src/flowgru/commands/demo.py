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
import json
import time
from pathlib import Path

import numpy as np

from flowgru.errors import FlowGRUError

MODELS = (("per-frame", "per_frame"), ("FlowGRU", "flowgru"))


def register(subparsers, name: str, help_text: str) -> argparse.ArgumentParser:
    p = subparsers.add_parser(name, help=help_text, description=__doc__.split("\n\n")[1])
    p.add_argument("--out", type=Path, default=Path("flowgru_demo"), help="output folder")
    p.add_argument("--seed", type=int, default=4242, help="seed of the drive (unseen)")
    p.add_argument("--frames", type=int, default=60, help="frames of the drive")
    p.add_argument("--flow", default="dis", help="flow backend the models see (dis)")
    p.set_defaults(func=run)
    return p


def _bundled(name: str):
    from flowgru.model.checkpoint import bundled_models, load_model, read_metadata

    path = bundled_models().get(name)
    if path is None:
        raise FlowGRUError(f"the bundled model {name!r} is missing from this installation")
    size = json.loads(read_metadata(path).get("size", "[416, 128]"))
    return load_model(path), (int(size[0]), int(size[1]))


def _render(out: Path, seed: int, frames: int, size: tuple[int, int]):
    from flowgru.data.groundtruth import list_sequences
    from flowgru.data.synthetic import writer
    from flowgru.data.synthetic.render import Intrinsics

    intr = Intrinsics.kitti(*size)
    writer.write_calib(out, intr)
    writer.write_drive(out, seed, frames, intr)
    return list_sequences(out)[0]


def _colour(depth: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Inverse depth between 1/hi and 1/lo through magma (near = bright), H×W×3 RGB."""
    import cv2

    inverse = 1.0 / np.maximum(depth, 1e-3)
    scaled = (inverse - 1.0 / hi) / (1.0 / lo - 1.0 / hi)
    index = (np.clip(scaled, 0, 1) * 255).astype(np.uint8)
    rgb = cv2.cvtColor(cv2.applyColorMap(index, cv2.COLORMAP_MAGMA), cv2.COLOR_BGR2RGB)
    return np.where((depth > 0)[..., None], rgb, 0).astype(np.uint8)


def _label(panel: np.ndarray, text: str) -> np.ndarray:
    import cv2

    panel = np.ascontiguousarray(panel)
    cv2.putText(panel, text, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1)
    return panel


def _frame(out: Path, seq, frame: int, streamers: dict, folders: dict, depth_range) -> np.ndarray:
    """Predict one frame with every model, write the PNGs, return the 2×2 video panel."""
    from flowgru.depth_io import write_depth_png
    from flowgru.infer.sinks import pad_even

    rgb, gt = seq.read_image(frame), seq.ground_truth(frame)
    depths = {label: streamer(rgb) for label, streamer in streamers.items()}
    # the true depth as a reference row: its TDT is the motion of the scene itself
    depths["ground truth"] = gt
    panels = [_label(rgb.copy(), "input")]
    for label, depth in depths.items():
        write_depth_png(out / "pred" / folders[label] / seq.relative_path(frame, ".png"), depth)
        panels.append(_label(_colour(depth, *depth_range), label))
    grid = np.concatenate([np.concatenate(panels[:2], 1), np.concatenate(panels[2:], 1)], 0)
    return pad_even(grid)


def _plot(path: Path, series: dict[str, tuple[list[int], list[float]]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from flowgru.atomic import atomic_path

    fig, ax = plt.subplots(figsize=(7, 3))
    for label, (frames, values) in series.items():
        ax.plot(frames, values, label=label, linewidth=1.3)
    ax.set_xlabel("frame")
    ax.set_ylabel("TDT (m)")
    ax.set_title("Temporal differences along trajectories (lower is more consistent)")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    from flowgru.atomic import atomic_path, write_text
    from flowgru.evaluate.report import accuracy_table, tdt_series, tdt_table
    from flowgru.evaluate.runner import evaluate_detailed
    from flowgru.infer.sinks import h264_writer
    from flowgru.infer.stream import DepthStreamer

    start = time.perf_counter()
    out: Path = args.out
    models = {label: _bundled(name) for label, name in MODELS}
    folders = {**dict(MODELS), "ground truth": "ground_truth"}
    size = next(iter(models.values()))[1]
    print(
        f"rendering synthetic drive (seed {args.seed}, {args.frames} frames, {size[0]}x{size[1]})"
    )
    seq = _render(out / "data", args.seed, args.frames, size)
    streamers = {
        label: DepthStreamer(model, flow=args.flow, size=msize, precision="fp32")
        for label, (model, msize) in models.items()
    }
    first_gt = seq.ground_truth(seq.frames[0])
    valid = first_gt[first_gt > 0]
    lo, hi = float(np.percentile(valid, 2)), float(np.percentile(valid, 98))

    print("streaming the drive through the bundled models")
    video = out / "demo.mp4"
    with atomic_path(video, suffix=".mp4") as tmp:
        writer = None
        try:
            for frame in seq.frames:
                grid = _frame(out, seq, frame, streamers, folders, (lo, hi))
                if writer is None:
                    writer = h264_writer(tmp, grid.shape[1], grid.shape[0], fps=10, quality=7)
                writer.send(grid.tobytes())
        finally:  # stop ffmpeg also when a frame fails
            if writer is not None:
                writer.close()

    print("scoring (Eigen metrics, TDT with the ground-truth flow)")
    summaries, series = {}, {}
    for label in (*models, "ground truth"):
        result = evaluate_detailed(
            out / "pred" / folders[label], out / "data", crop="none", tdt_flow="gt", label=label
        )
        summaries[label] = result.summary
        series[label] = next(iter(tdt_series(result.records).values()), ([], []))
    _plot(out / "tdt.png", series)
    rows = list(summaries.items())
    table = (
        f"Synthetic drive, seed {args.seed}, {len(seq.frames)} frames, cap 0-80 m, no crop, "
        "median scaling; TDT with the ground-truth flow.\n\n"
        + accuracy_table(rows)
        + "\n\n"
        + tdt_table(rows)
        + "\n"
    )
    write_text(out / "metrics.md", table)
    write_text(out / "metrics.json", json.dumps(summaries, indent=2, default=str) + "\n")
    print("\n" + table)
    elapsed = time.perf_counter() - start
    print(f"done in {elapsed:.0f} s:")
    for name in ("demo.mp4", "tdt.png", "metrics.md", "metrics.json", "pred", "data"):
        print(f"  {out / name}")
    return 0
