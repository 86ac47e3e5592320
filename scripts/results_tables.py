"""Combine the JSON/CSV results of scripts/reproduce.sh into the tables and plot of
docs/results.md.  Usage: python scripts/results_tables.py RESULTS_DIR [--plot FILE.png]"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

from flowgru.evaluate.report import accuracy_table, tdt_table

ORDER = ["per_frame", "convgru", "flowgru_noconf", "flowgru", "ground_truth"]
LABELS = {
    "per_frame": "per-frame (memory none)",
    "convgru": "ConvGRU (no warp)",
    "flowgru_noconf": "FlowGRU w/o confidence",
    "flowgru": "FlowGRU",
    "ground_truth": "true depth (reference)",
}
SETS = [
    ("synth", "gt", "Unseen synthetic drives (5 × 60 frames), TDT with the ground-truth flow"),
    ("synth", "farneback", "Unseen synthetic drives, TDT with Farneback flow"),
    ("kitti", "farneback", "Real KITTI snippet (48 frames, Velodyne GT, Garg crop), TDT Farneback"),
]


def load(results: Path, dataset: str, flow: str) -> list[tuple[str, dict]]:
    rows = []
    for name in ORDER:
        path = results / f"{dataset}_{name}_{flow}.json"
        if path.is_file():
            rows.append((name, json.loads(path.read_text())))
    return rows


def relative(rows: list[tuple[str, dict]], key: str) -> str:
    values = dict((name, r.get(key)) for name, r in rows)
    base, ours = values.get("per_frame"), values.get("flowgru")
    if not base or ours is None:
        return "n/a"
    return f"{100 * (ours - base) / base:+.1f} %"


def plot(results: Path, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [("synth", "gt", "synthetic drive (GT flow)"), ("kitti", "farneback", "KITTI")]
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.2))
    for ax, (dataset, flow, title) in zip(axes, panels):
        for name in ORDER:
            path = results / f"{dataset}_{name}_{flow}.csv"
            if not path.is_file():
                continue
            with open(path) as f:
                rows = [r for r in csv.DictReader(f) if r.get("tdt") not in (None, "")]
            if not rows:
                continue
            first = rows[0]["sequence"]
            pts = sorted((int(r["frame"]), float(r["tdt"])) for r in rows if r["sequence"] == first)
            ax.plot([p[0] for p in pts], [p[1] for p in pts], label=LABELS[name], linewidth=1.2)
            ax.set_title(f"{title}: {first.split('/')[1]}", fontsize=9)
        ax.set_xlabel("frame")
        ax.set_ylabel("TDT (m)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=110)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("results", type=Path)
    parser.add_argument("--plot", type=Path, default=None)
    args = parser.parse_args()
    for dataset, flow, title in SETS:
        rows = load(args.results, dataset, flow)
        if not rows:
            continue
        named = [(LABELS[n], r) for n, r in rows]
        print(f"### {title}\n")
        print(accuracy_table(named) + "\n")
        print(tdt_table(named) + "\n")
        line = (
            f"FlowGRU vs per-frame: TDT {relative(rows, 'tdt')}, "
            f"Abs Rel {relative(rows, 'abs_rel')}"
        )
        values = {name: r.get("tdt") for name, r in rows}
        if all(values.get(k) is not None for k in ("per_frame", "flowgru", "ground_truth")):
            floor = values["ground_truth"]
            excess = (values["flowgru"] - floor) / (values["per_frame"] - floor) - 1
            line += f"; TDT in excess of the true depth's: {100 * excess:+.1f} %"
        print(line + "\n")
    if args.plot:
        plot(args.results, args.plot)


if __name__ == "__main__":
    main()
