"""Score trainer checkpoints on the validation drives, as the trainer's own validation does
(``flowgru.train.validate``: the model streamed over the first ``val.frames`` frames of up to
``val.sequences`` drives, median scaling per frame, cap 80 m, no crop, TDT with the DIS flow
the model saw), for checkpoints the run did not validate (the trainer validates every
``val.every`` epochs) and for choosing the reported checkpoint by the validation drives only.

    python scripts/issue26_validate.py CKPT_OR_RUN... --val DATA/synth_val [--out FILE.jsonl]
        [--frames N --sequences N]     (default: the run's val.frames and val.sequences)

A run folder stands for all its checkpoints; ``bundled:NAME`` scores a model bundled in the
package (``bundled:flowgru``, ``bundled:per_frame``: the bar the new runs must beat) with the
validation settings of ``synthetic_cpu_long``. Each result is a JSON line (run, step, epoch,
metrics) printed and appended to ``--out``; checkpoints already in ``--out`` are skipped.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def checkpoints(paths: list[Path]) -> list[Path]:
    from flowgru.train.checkpoint import list_checkpoints

    found: list[Path] = []
    for p in paths:
        if str(p).startswith("bundled:"):
            found.append(p)
        elif p.is_dir():
            folder = p / "checkpoints" if (p / "checkpoints").is_dir() else p
            found += [path for _, path in list_checkpoints(folder)]
        else:
            found.append(p)
    return found


def score(path: Path, val_root: Path, frames: int | None, sequences: int | None) -> dict:
    import torch

    from flowgru.model import FlowGRU
    from flowgru.train.checkpoint import load_checkpoint
    from flowgru.train.config import config_from_dict
    from flowgru.train.validate import validate
    from flowgru.weights import check_state

    if str(path).startswith("bundled:"):
        from flowgru.train.config import load_config
        from flowgru.weights import load_model

        net = load_model(str(path).removeprefix("bundled:"))
        cfg = load_config("synthetic_cpu_long")
        cfg.model = net.config
        state = {"position": {"step": None, "epoch": None, "batch": None}}
    else:
        state = load_checkpoint(path)
        cfg = config_from_dict(state["config"])
        net = FlowGRU(cfg.model)
        check_state(net, state.get("model"), str(path))
        net.load_state_dict(state["model"])
    cfg.val.root = str(val_root)
    cfg.val.frames = frames or cfg.val.frames
    cfg.val.sequences = sequences or cfg.val.sequences
    net.eval()
    with torch.no_grad():
        metrics = validate(net, cfg, torch.device("cpu"), "fp32")
    pos = state["position"]
    return {
        "checkpoint": str(path),
        "memory": cfg.model.memory,
        "step": pos["step"],
        "epoch": pos["epoch"],
        "batch": pos["batch"],
        "val_frames": cfg.val.frames,
        "val_sequences": cfg.val.sequences,
        **metrics,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("paths", nargs="+", type=Path, help="checkpoints or run folders")
    p.add_argument("--val", required=True, type=Path, help="the validation drives' root")
    p.add_argument("--frames", type=int, default=None, help="default: the run's val.frames")
    p.add_argument("--sequences", type=int, default=None, help="default: the run's")
    p.add_argument("--out", type=Path, default=None, help="JSON lines, appended")
    args = p.parse_args(argv)
    done = set()
    if args.out is not None and args.out.exists():
        done = {json.loads(line)["checkpoint"] for line in args.out.read_text().splitlines()}
    for path in checkpoints(args.paths):
        if str(path) in done:
            continue
        record = score(path, args.val, args.frames, args.sequences)
        line = json.dumps(record)
        print(line, flush=True)
        if args.out is not None:
            with open(args.out, "a", encoding="utf-8") as f:
                f.write(line + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
