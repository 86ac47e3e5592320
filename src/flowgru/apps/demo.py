"""The demo pipeline behind ``flowgru demo``: a synthetic drive no bundled model saw, streamed
through the bundled models by the same engine as ``flowgru predict``, scored by the same
evaluation as ``flowgru evaluate``, and shown as a video, a TDT plot and the paper's tables."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from flowgru.errors import FlowGRUError

MODELS = (("per-frame", "per_frame"), ("FlowGRU", "flowgru"))
GROUND_TRUTH = "ground truth"


def bundled(name: str):
    """A bundled model and the (width, height) it was trained at."""
    from flowgru.weights import bundled_models, load_model, read_metadata

    path = bundled_models().get(name)
    if path is None:
        raise FlowGRUError(f"the bundled model {name!r} is missing from this installation")
    size = json.loads(read_metadata(path).get("size", "[416, 128]"))
    return load_model(path), (int(size[0]), int(size[1]))


def render_drive(out: Path, seed: int, frames: int, size: tuple[int, int]):
    """A synthetic drive in the KITTI layout under ``out``; returns its sequence."""
    from flowgru.data.groundtruth import list_sequences
    from flowgru.data.synthetic import writer
    from flowgru.data.synthetic.render import Intrinsics

    intr = Intrinsics.kitti(*size)
    writer.write_calib(out, intr)
    writer.write_drive(out, seed, frames, intr)
    return list_sequences(out)[0]


def predict_sequence(
    model, size, seq, pred_root: Path, flow: str = "dis", device: str = "cpu"
) -> None:
    """Depth PNGs of every frame of ``seq`` under ``pred_root`` (the ``predict`` engine, fp32
    on ``device``)."""
    from flowgru.engine.sinks import DepthPngSink
    from flowgru.engine.stream import StreamJob, stream
    from flowgru.engine.streamer import DepthStreamer

    job = StreamJob(
        seq.key,
        lambda: (seq.read_image(f) for f in seq.frames),
        lambda i: seq.relative_path(seq.frames[i], ".png"),
        count=len(seq.frames),
    )
    streamer = DepthStreamer(model, flow=flow, size=size, precision="fp32", device=device)
    stream(streamer, job, [DepthPngSink(pred_root)])


def write_ground_truth(seq, root: Path) -> None:
    from flowgru.io.depth_png import write_depth_png

    for frame in seq.frames:
        write_depth_png(root / seq.relative_path(frame, ".png"), seq.ground_truth(frame))


def _label(panel: np.ndarray, text: str) -> np.ndarray:
    import cv2

    panel = np.ascontiguousarray(panel)
    cv2.putText(panel, text, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1)
    return panel


def write_video(path: Path, seq, roots: dict[str, Path], fps: float = 10) -> None:
    """Input | one panel per depth folder (2×2), one fixed colour range from the first GT."""
    from flowgru.atomic import atomic_path
    from flowgru.engine.sinks import H264Writer, pad_even
    from flowgru.io.depth_png import read_depth_png
    from flowgru.viz import colour_depth

    first = seq.ground_truth(seq.frames[0])
    near, far = (float(v) for v in np.percentile(first[first > 0], (2, 98)))
    with atomic_path(path, suffix=".mp4") as tmp:
        writer = None
        try:
            for frame in seq.frames:
                panels = [_label(seq.read_image(frame), "input")]
                for label, root in roots.items():
                    depth = read_depth_png(root / seq.relative_path(frame, ".png"))
                    panels.append(_label(colour_depth(depth, near, far), label))
                top, bottom = np.concatenate(panels[:2], 1), np.concatenate(panels[2:], 1)
                grid = pad_even(np.concatenate([top, bottom], 0))
                if writer is None:
                    writer = H264Writer(tmp, grid.shape[1], grid.shape[0], fps=fps, quality=7)
                writer.send(grid.tobytes())
        finally:  # stop ffmpeg also when a frame fails
            if writer is not None:
                writer.close()


def plot_tdt(path: Path, series: dict[str, tuple[list[int], list[float]]]) -> None:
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


def score(out: Path, seq, roots: dict[str, Path], seed: int) -> str:
    """Tables II/III of every folder (GT flow for TDT), the plot; returns the Markdown."""
    from flowgru.atomic import write_text
    from flowgru.evaluate.report import accuracy_table, tdt_series, tdt_table
    from flowgru.evaluate.runner import evaluate_detailed

    summaries, series = {}, {}
    for label, root in roots.items():
        result = evaluate_detailed(root, out / "data", crop="none", tdt_flow="gt", label=label)
        summaries[label] = result.summary
        series[label] = next(iter(tdt_series(result.records).values()), ([], []))
    plot_tdt(out / "tdt.png", series)
    rows = list(summaries.items())
    table = (
        f"Synthetic drive, seed {seed}, {len(seq.frames)} frames, cap 0-80 m, no crop, "
        "median scaling; TDT with the ground-truth flow.\n\n"
        + accuracy_table(rows)
        + "\n\n"
        + tdt_table(rows)
        + "\n"
    )
    write_text(out / "metrics.md", table)
    write_text(out / "metrics.json", json.dumps(summaries, indent=2, default=str) + "\n")
    return table
