"""``flowgru train --config FILE [--out DIR] [--resume] [--set key=value ...]``.

Runs single-process, or one process per GPU/CPU slot under
``torchrun --nproc_per_node N -m flowgru train ...``. ``--config`` takes a YAML file or the
name of a shipped config (``kitti_paper``, ``cityscapes_pretrain``, ``kitti_finetune``,
``synthetic_cpu_small``); ``--set section.key=value`` overrides a key (YAML-typed). An --out
that already holds a run needs ``--resume`` (continue) or ``--force`` (start over).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def register(subparsers, name: str = "train", help_text: str | None = None) -> None:
    p = subparsers.add_parser(name, help=help_text, description=__doc__.splitlines()[0])
    p.add_argument("--config", required=True, help="YAML file or shipped config name")
    p.add_argument("--out", default=None, help="output folder (default: runs/CONFIG_NAME)")
    p.add_argument(
        "--resume", action="store_true", help="continue from the latest checkpoint in --out"
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="start over in an --out that holds a run (deletes its checkpoints, log, weights)",
    )
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config key, e.g. train.bptt=3",
    )
    p.add_argument(
        "--device",
        choices=("auto", "cpu", "cuda"),
        default=None,
        help="train.device (auto: a GPU per process when there are enough, else the CPU)",
    )
    p.add_argument("--print-config", action="store_true", help="print the resolved config and exit")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from flowgru.process import setup_process

    setup_process()  # before torch loads: OpenMP spin bound, freed memory kept for reuse
    from flowgru.train.config import dump_config, load_config

    overrides = list(args.overrides)
    if args.device is not None:
        overrides.append(f"train.device={args.device}")
    cfg = load_config(args.config, overrides)
    if args.print_config:
        print(dump_config(cfg), end="")
        return 0
    from flowgru.train.checkpoint import prepare_run_dir
    from flowgru.train.loop import train
    from flowgru.train.run_folder import train_run_folder

    stem = Path(str(args.config)).name.removesuffix(".yaml").removesuffix(".yml")
    out = Path(args.out) if args.out else Path("runs") / stem
    from flowgru.train.distributed import env_world

    is_main = env_world()[0] == 0  # torchrun's variables checked before any work
    # before anything is deleted; one process locks --out (the others of a torchrun share it)
    owned = train_run_folder(out, cfg, args.config, args.force, lock=is_main)
    from flowgru.budget import check_train_memory

    check_train_memory(cfg)  # a crop or batch that cannot fit: refused before any work
    if is_main:
        owned.hold()  # locked from here to the end: a second train into --out is refused now
    try:
        prepare_run_dir(out, args.resume, args.force, is_main=is_main)
        if is_main:
            owned.remove_orphans()  # config.yaml, log.jsonl, ... of a killed run: one pattern
        # the run's entries recorded as it starts writing: a run killed at once stays ours
        summary = train(cfg, out, resume=args.resume, on_start=owned.record if is_main else None)
    except BaseException:
        if is_main:
            owned.rollback()  # refused before writing (a bad init_from): no empty new --out
        raise
    if is_main:
        owned.record()  # .flowgru_outputs.json: what --force may delete later
    if summary.get("rank", 0) == 0:
        print(json.dumps({k: summary[k] for k in ("step", "updates", "loss", "val", "out_dir")}))
    return 0
