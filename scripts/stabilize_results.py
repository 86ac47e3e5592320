"""The stabiliser's and the cut detector's results table for docs/results.md (issue 12).

    python scripts/stabilize_results.py --work DIR [--doc docs/results.md] [--plot FILE]

Steps (each skipped when its output exists under --work):

1. ``flowgru synth`` the unseen evaluation drives (seeds 1000-1004, 60 frames, 416×128, as in
   docs/results.md) and ``flowgru predict`` them with the bundled per-frame model and FlowGRU;
2. ``flowgru stabilize`` each drive's predictions with its frames (defaults: DIS ``fast``,
   cuts ``auto``);
3. ``flowgru evaluate`` before and after (crop none, median-frame alignment, TDT with the
   drives' exact flow; TAE with their poses; OPW) into ``results/stabilize_*.json``;
4. the cut detector on the five drives played one after the other (4 known cuts, 295 pairs
   inside drives), with DIS ``medium`` as in ``predict``;
5. the tables, between the markers ``<!-- stabilize:begin -->`` / ``<!-- stabilize:end -->``
   of --doc, and a plot of TDT per frame (mean over the drives) before and after.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BEGIN, END = "<!-- stabilize:begin -->", "<!-- stabilize:end -->"
MODELS = (("per_frame", "per-frame (bundled)"), ("flowgru", "FlowGRU (bundled)"))


def flowgru(*args: str) -> None:
    cmd = [sys.executable, "-m", "flowgru", *args]
    print("+", " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True)


def stabilised(work: Path, data: Path, name: str) -> Path:
    """Stabilise each drive; lay the outputs out like the predictions (for evaluate)."""
    from flowgru.data.groundtruth import list_sequences

    pred, out = work / "pred" / name, work / "stab" / name
    runs = work / "stab_runs" / name
    for seq in list_sequences(data):
        target = out / seq.rel_dir
        if target.is_dir() and len(list(target.glob("*.png"))) == len(seq.frames):
            continue
        run = runs / seq.key.replace("/", "_")
        frames = seq.images[seq.frames[0]].parent
        flowgru(
            "stabilize",
            "--pred",
            str(pred / seq.rel_dir),
            "--frames",
            str(frames),
            "--out",
            str(run),
            "--quiet",
        )
        target.mkdir(parents=True, exist_ok=True)
        for i, frame in enumerate(seq.frames):
            shutil.copyfile(run / "depth" / f"{i:010d}.png", target / f"{frame:010d}.png")
        summary = json.loads((run / "summary.json").read_text())
        (target.parent / f"{target.name}.cuts.json").write_text(json.dumps(summary["cuts"]))
    return out


def evaluated(pred: Path, data: Path, label: str, results: Path) -> dict:
    path = results / f"stabilize_{label}.json"
    if not path.is_file():
        flowgru(
            "evaluate",
            "--pred",
            str(pred),
            "--data",
            str(data),
            "--crop",
            "none",
            "--tdt-flow",
            "gt",
            "--label",
            label,
            "--out",
            str(path),
            "--per-frame",
            str(path.with_suffix(".csv")),
            "--quiet",
        )
    return json.loads(path.read_text())


def cut_check(data: Path) -> dict:
    from flowgru.data.groundtruth import list_sequences
    from flowgru.engine.cuts import Cuts
    from flowgru.flow.backends import get_backend

    flow = get_backend("dis", preset="medium")
    frames, truth = [], []
    for seq in list_sequences(data):
        if frames:
            truth.append(len(frames))
        frames += [seq.read_image(f) for f in seq.frames]
    cuts = Cuts()
    cuts.begin("all")
    for i in range(1, len(frames)):
        cuts.check(i, frames[i - 1], frames[i], flow(frames[i - 1], frames[i]))
    found = cuts.end()
    return {
        "cuts": truth,
        "found": found,
        "missed": sorted(set(truth) - set(found)),
        "false": sorted(set(found) - set(truth)),
        "pairs_inside": len(frames) - 1 - len(truth),
    }


def per_frame_tdt(csv_path: Path) -> dict[int, float]:
    import csv

    by_frame: dict[int, list[float]] = {}
    with open(csv_path) as f:
        for row in csv.DictReader(f):
            if row.get("tdt"):
                by_frame.setdefault(int(row["frame"]), []).append(float(row["tdt"]))
    return {k: float(np.mean(v)) for k, v in sorted(by_frame.items())}


def change(after: float, before: float) -> str:
    return f"{100 * (after / before - 1):+.1f} %"


def table(rows: list[tuple[str, dict, dict]], cuts: dict) -> str:
    lines = [
        "| Input | | Abs Rel | δ<1.25 | TDT | TDT<1 | TAE | OPW |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    summary = []
    for label, before, after in rows:
        for tag, r in (("as predicted", before), ("stabilised", after)):
            lines.append(
                f"| {label} | {tag} | {r['abs_rel']:.4f} | {r['a1']:.3f} | {r['tdt']:.3f} | "
                f"{r['tdt_lt1']:.3f} | {r['tae']:.4f} | {r['opw']:.4f} |"
            )
        summary.append(
            f"- {label}: TDT {change(after['tdt'], before['tdt'])}, Abs Rel "
            f"{change(after['abs_rel'], before['abs_rel'])}, TAE "
            f"{change(after['tae'], before['tae'])}, OPW {change(after['opw'], before['opw'])}"
        )
    lines.append("")
    lines += summary
    lines.append("")
    lines.append(
        f"Cut detector on the five drives played back to back (DIS medium, thresholds of "
        f"`flowgru.engine.cuts`): {len(cuts['cuts'])} true cuts at {cuts['cuts']}, found "
        f"{cuts['found']}; missed {len(cuts['missed'])}, false cuts {len(cuts['false'])} in "
        f"{cuts['pairs_inside']} pairs inside drives."
    )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--doc", type=Path, default=ROOT / "docs" / "results.md")
    ap.add_argument("--results", type=Path, default=ROOT / "results")
    ap.add_argument("--plot", type=Path, default=ROOT / "docs" / "stabilize_tdt.png")
    args = ap.parse_args()
    work, data = args.work, args.work / "synth_eval"
    if (
        not (data / "2000_01_01").is_dir()
        or len(list((data / "2000_01_01").glob("*/synth.json"))) < 5
    ):
        flowgru(
            "synth",
            "--out",
            str(data),
            "--drives",
            "5",
            "--frames",
            "60",
            "--seed",
            "1000",
            "--size",
            "416x128",
        )
    rows, curves = [], {}
    for name, label in MODELS:
        pred = work / "pred" / name
        if not (pred / "summary.json").is_file():
            flowgru(
                "predict",
                str(data),
                "--out",
                str(pred),
                "--checkpoint",
                name,
                "--no-video",
                "--quiet",
                "--device",
                "cpu",
            )
        before = evaluated(pred, data, f"{name}_before", args.results)
        after = evaluated(stabilised(work, data, name), data, f"{name}_after", args.results)
        rows.append((label, before, after))
        for tag in ("before", "after"):
            curves[f"{label}, {tag}"] = per_frame_tdt(args.results / f"stabilize_{name}_{tag}.csv")
    cuts_path = args.results / "stabilize_cuts.json"
    if not cuts_path.is_file():
        cuts_path.write_text(json.dumps(cut_check(data), indent=1) + "\n")
    text = table(rows, json.loads(cuts_path.read_text()))
    print(text)
    doc = args.doc.read_text()
    if BEGIN in doc and END in doc:
        head, rest = doc.split(BEGIN, 1)
        doc = head + BEGIN + "\n" + text + "\n" + END + rest.split(END, 1)[1]
        args.doc.write_text(doc)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.2))
    for key, curve in curves.items():
        ax.plot(
            list(curve),
            list(curve.values()),
            label=key,
            linestyle="-" if key.endswith("after") else "--",
        )
    ax.set_xlabel("frame")
    ax.set_ylabel("TDT (m), mean of 5 drives")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(args.plot, dpi=110)


if __name__ == "__main__":
    main()
