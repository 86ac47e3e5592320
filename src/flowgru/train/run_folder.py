"""``flowgru train``'s --out: what in it is a run of flowgru's, and the inputs it may not hold
(the output-safety rule of :mod:`flowgru.outputs`)."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

from flowgru.errors import ConfigError
from flowgru.outputs import OutputFolder, PathLike, check_disjoint, real_path
from flowgru.train.checkpoint import RUN_ENTRIES


def _legacy_run(folder: Path) -> list[str]:
    """The run entries of a flowgru train from before ``.flowgru_outputs.json``. Only a log
    whose first line is the trainer's ``start`` event proves one (a ``config.yaml`` or a
    ``ckpt_*.pt`` alone may be anybody's: ``--force`` would delete them)."""
    try:
        with open(folder / "log.jsonl", encoding="utf-8") as log:
            first = json.loads(log.readline(1 << 16))
    except (OSError, ValueError):
        return []
    if not (isinstance(first, dict) and first.get("event") == "start" and "world_size" in first):
        return []
    return [name for name in RUN_ENTRIES if os.path.lexists(folder / name)]


def train_run_folder(
    out: PathLike, cfg, config: PathLike | None, force: bool, lock: bool = True
) -> OutputFolder:
    """``flowgru train``'s --out: disjoint from the config file, the data and the split
    files, the validation data and ``init_from``; every run entry present (``checkpoints/``,
    ``tb/``, ...) must be flowgru train's, whatever the flags: ``--force`` would delete a
    foreign one and ``--resume`` would mix a run into it, so a foreign entry is refused with
    advice that works (move it or choose another --out). Call :meth:`OutputFolder.record`
    once the run folder is prepared."""
    out = Path(out)
    data, val, train = cfg.data, cfg.val, cfg.train
    owned = OutputFolder(out, "--out", "train", legacy=_legacy_run, lock=lock)  # rank 0 locks
    inputs: list[tuple[str, PathLike | None]] = []
    if config is not None and Path(config).is_file():
        # resuming with the run's own copy, which flowgru wrote; a config.yaml of the user's
        # in --out is an input the run would write over
        own_copy = real_path(config) == real_path(out / "config.yaml")
        if not (own_copy and owned.owns("config.yaml")):
            inputs.append(("--config", config))
    if data.kind != "toy":
        inputs += [("data.root", data.root), ("data.gt_root", data.gt_root)]
    inputs += [("data.split", data.split), ("val.root", val.root), ("val.split", val.split)]
    inputs.append(("train.init_from", train.init_from))
    check_disjoint([("--out", out)], inputs)
    from flowgru.data.groundtruth import check_not_a_data_root

    check_not_a_data_root(out)  # checkpoints among another data set's drives
    if data.kind != "toy" and data.flow_cache is not None:  # as flowgru flow's --cache
        check_disjoint(
            [("data.flow_cache", data.flow_cache)],
            [("data.root", data.root)],
            allow_inside=[("data.flow_cache", "data.root")],
        )
        _check_cache_not_among_frames(Path(data.flow_cache))
    # before prepare_run_dir's "already holds a run": only a run of flowgru's is one
    owned.claim(RUN_ENTRIES, write=False)
    return owned


def _check_cache_not_among_frames(cache: Path) -> None:
    """A flow cache inside a camera's frames folder (``DRIVE/image_0X/data``) would put its
    folders among the frames, as ``flowgru flow --cache`` refuses too."""
    resolved = Path(os.path.realpath(cache))
    for folder in (resolved, *resolved.parents):
        if folder.name == "data" and re.fullmatch(r"image_0\d", folder.parent.name):
            raise ConfigError(
                f"{cache}: data.flow_cache lies inside the frames folder {folder}; choose a "
                "folder outside the cameras' frames (the default is DATA_ROOT/flow_cache)"
            )
