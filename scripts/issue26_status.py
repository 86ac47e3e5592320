"""Where the issue-26 runs stand, from their ``log.jsonl`` (docs/results.md, "Retraining in
progress (issue 26)").

    python scripts/issue26_status.py [RUNS] [--markdown]

RUNS (default ``data_issue26/runs`` beside the repository) holds ``flowgru/`` and
``per_frame/``. For each run: the latest checkpoint's step and epoch, the wall time of every
stretch (from its ``start`` event to its last event; a stretch paused with SIGSTOP counts its
pause), the latest training loss, and the validation curve (means over the validation
drives' frames: Abs Rel, RMSE, δ<1.25, TDT with the DIS flow the model saw). ``--markdown``
prints the tables for docs.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

NAMES = ("flowgru", "per_frame")
# the drives and runs of scripts/issue26_data.sh and issue26_train.sh: beside the repository
DEFAULT_RUNS = Path(__file__).resolve().parents[2] / "data_issue26" / "runs"


def read_events(path: Path) -> list[dict]:
    events = []
    for line in path.read_text().splitlines():
        try:
            events.append(json.loads(line))
        except json.JSONDecodeError:  # a line cut by a kill
            continue
    return events


def summarise(run: Path) -> dict:
    events = read_events(run / "log.jsonl")
    stretches, current = [], None
    for e in events:
        if e["event"] == "start":
            if current:
                stretches.append(current)
            current = {
                "from_step": e["step"],
                "t0": e["time"],
                "t1": e["time"],
                "to_step": e["step"],
            }
        elif current is not None:
            current["t1"] = e["time"]
            current["to_step"] = max(current["to_step"], e.get("step", 0))
    if current:
        stretches.append(current)
    ckpts = [e for e in events if e["event"] == "checkpoint"]
    train = [e for e in events if e["event"] == "train"]
    val = {}
    for e in events:  # a step validated twice (a resumed stretch) keeps its last record
        if e["event"] == "val":
            val[e["step"]] = e
    return {
        "stretches": stretches,
        "wall_s": sum(s["t1"] - s["t0"] for s in stretches),
        "checkpoint": ckpts[-1] if ckpts else None,
        "last_train": train[-1] if train else None,
        "val": [val[k] for k in sorted(val)],
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="?", default=DEFAULT_RUNS, type=Path)
    p.add_argument("--markdown", action="store_true")
    args = p.parse_args(argv)
    for name in NAMES:
        if not (args.runs / name / "log.jsonl").exists():
            print(f"{name}: no log yet")
            continue
        s = summarise(args.runs / name)
        ck, tr = s["checkpoint"], s["last_train"]
        where = f"step {ck['step']}, epoch {ck['epoch']}" if ck else "none"
        loss = f"{tr['total']:.4f} at step {tr['step']}" if tr and "total" in tr else "-"
        print(
            f"## {name}: latest checkpoint {where}; wall {s['wall_s'] / 60:.1f} min in "
            f"{len(s['stretches'])} stretch(es); training loss {loss}"
        )
        if args.markdown:
            print("\n| step | epoch | Abs Rel | RMSE | δ<1.25 | TDT (DIS) | TDT<1 |")
            print("| ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
        for v in s["val"]:
            cells = [v["step"], v["epoch"]] + [
                f"{v[k]:.3f}" if k in v else "-"
                for k in ("abs_rel", "rmse", "a1", "tdt", "tdt_lt1")
            ]
            if args.markdown:
                print("| " + " | ".join(str(c) for c in cells) + " |")
            else:
                print("  val", *cells)
        print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
