"""Trainer checkpoints: everything needed to continue a run exactly where it stopped.

A checkpoint ``ckpt_STEP.pt`` (STEP = batches done, 8 digits) is a dict with ``model``
(state_dict, without DDP's ``module.`` prefix), ``optimizer``, ``schedule``, ``rng`` (one
entry per rank: python, numpy, torch CPU and, on CUDA, the rank's own GPU's state),
``position`` (``epoch`` 1-based, ``batch`` = batches of that epoch already done, ``step`` =
global batches, ``updates`` = optimiser steps), ``config`` (the full training config dict)
and ``world_size``.
``flowgru.weights.load_model`` reads these files too (``model`` + ``config``).

Files are written atomically (temporary file + rename), so every ``ckpt_*.pt`` present is
complete; ``latest_checkpoint`` is the one with the highest step; ``prune`` keeps the last N.
"""

from __future__ import annotations

import os
import random
import re
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import torch

from flowgru.atomic import atomic_path, remove_orphans
from flowgru.errors import CheckpointError, ConfigError
from flowgru.safeload import load_torch_file

PATTERN = re.compile(r"^ckpt_(\d{8})\.pt$")


def checkpoint_name(step: int) -> str:
    return f"ckpt_{step:08d}.pt"


def list_checkpoints(folder: str | os.PathLike) -> list[tuple[int, Path]]:
    """(step, path) of every complete checkpoint in ``folder``, by ascending step."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    found = []
    for path in folder.iterdir():
        m = PATTERN.match(path.name)
        if m:
            found.append((int(m.group(1)), path))
    return sorted(found)


def latest_checkpoint(folder: str | os.PathLike) -> Path | None:
    found = list_checkpoints(folder)
    return found[-1][1] if found else None


def rng_state(device: torch.device | None = None) -> dict[str, Any]:
    """Python, NumPy, torch and (on a CUDA ``device``) that device's RNG states as plain
    values and tensors only, so that a checkpoint loads with ``weights_only=True``. Only the
    rank's own GPU: a resume may see fewer GPUs than the run that saved."""
    name, keys, pos, has_gauss, gauss = np.random.get_state()
    state = {
        "python": random.getstate(),
        "numpy": [name, torch.from_numpy(np.asarray(keys, np.int64)), pos, has_gauss, gauss],
        "torch": torch.get_rng_state(),
    }
    if device is not None and device.type == "cuda":
        state["cuda"] = torch.cuda.get_rng_state(device)
    return state


def set_rng_state(state: dict[str, Any], device: torch.device | None = None) -> None:
    """Restore :func:`rng_state`'s values; the CUDA state goes to ``device`` (a CUDA run's
    own GPU). Checkpoints of older versions hold a list, one state per visible GPU: the entry
    of ``device``'s index is used where there is one."""
    random.setstate(_as_python_state(state["python"]))
    name, keys, pos, has_gauss, gauss = state["numpy"]
    keys = keys.numpy() if isinstance(keys, torch.Tensor) else np.asarray(keys)
    np.random.set_state((name, keys.astype(np.uint32), int(pos), int(has_gauss), float(gauss)))
    torch.set_rng_state(state["torch"])
    cuda = state.get("cuda")
    if cuda is None or device is None or device.type != "cuda":
        return
    if isinstance(cuda, (list, tuple)):  # an older checkpoint: every visible GPU's state
        index = device.index or 0
        if index >= len(cuda):
            return
        cuda = cuda[index]
    torch.cuda.set_rng_state(cuda, device)


def _as_python_state(state: Any) -> tuple:
    """``random.setstate`` wants tuples; a round trip may give lists."""
    version, internal, gauss = state
    return (version, tuple(internal), gauss)


def save_checkpoint(path: str | os.PathLike, payload: dict[str, Any]) -> Path:
    """Write ``payload`` to ``path`` atomically."""
    path = Path(path)
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)
    return path


def load_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """Read a trainer checkpoint with ``weights_only=True`` (no code in it can run)."""
    path = Path(path)
    data = load_torch_file(path)
    if not isinstance(data, dict):
        raise CheckpointError(f"{path}: not a trainer checkpoint (a {type(data).__name__})")
    missing = [k for k in ("model", "optimizer", "position", "config") if k not in data]
    if not isinstance(data, dict) or missing:
        raise CheckpointError(f"{path}: not a trainer checkpoint (missing {missing})")
    return data


def prune(folder: str | os.PathLike, keep_last: int) -> list[Path]:
    """Delete all but the ``keep_last`` newest checkpoints; returns the deleted paths."""
    found = list_checkpoints(folder)
    removed = []
    for _, path in found[: max(0, len(found) - keep_last)]:
        path.unlink(missing_ok=True)
        removed.append(path)
    return removed


# ------------------------------------------------------------------------------ run folders
RUN_ENTRIES = ("config.yaml", "log.jsonl", "model.safetensors", "checkpoints", "tb")


def run_entries(out_dir: str | os.PathLike) -> list[str]:
    """The names of ``RUN_ENTRIES`` present in ``out_dir``: a past run lives there if any."""
    out_dir = Path(out_dir)
    return [name for name in RUN_ENTRIES if (out_dir / name).exists()]


def prepare_run_dir(
    out_dir: str | os.PathLike, resume: bool, force: bool, is_main: bool = True
) -> list[Path]:
    """Refuse to train over an existing run unless ``resume`` or ``force``; return removals.

    ``resume`` keeps everything (training continues from the latest checkpoint). ``force``
    starts over: the old run's checkpoints, log, TensorBoard files and final weights are
    deleted first (by the main process), so no older checkpoint with a higher step number
    stays mixed in. Temporary files of a killed run are removed in both cases.
    """
    out_dir = Path(out_dir)
    if resume and force:
        raise ConfigError("--resume and --force exclude each other (continue, or start over)")
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError(f"{out_dir}: --out exists and is not a folder")
    present = run_entries(out_dir)
    linked = [name for name in RUN_ENTRIES if (out_dir / name).is_symlink()]
    if linked:  # --force would delete, and a run write, through it into the folder it names
        raise ConfigError(
            f"{out_dir / linked[0]}: is a symbolic link; a run's entries are never written or "
            "deleted through one: replace it with a folder or file of its own, or choose "
            "another --out"
        )
    if present and not (resume or force):
        raise ConfigError(
            f"{out_dir}: already holds a run ({', '.join(present)}); pass --resume to continue "
            "it or --force to start over (deletes its checkpoints, log and weights)"
        )
    removed: list[Path] = []
    if not is_main:
        return removed
    if force and present:
        for name in ("log.jsonl", "model.safetensors"):
            if (out_dir / name).is_file():
                (out_dir / name).unlink()
                removed.append(out_dir / name)
        for _, path in list_checkpoints(out_dir / "checkpoints"):
            path.unlink()
            removed.append(path)
        if (out_dir / "tb").is_dir():
            shutil.rmtree(out_dir / "tb")
            removed.append(out_dir / "tb")
    removed += remove_orphans(out_dir / "checkpoints", recursive=False)
    return removed


def check_resume_config(state: dict[str, Any], model_config: dict[str, Any], path: Path) -> None:
    """CheckpointError when the checkpoint's model config differs from the run's."""
    saved = state.get("config", {})
    saved = saved.get("model", saved) if isinstance(saved, dict) else {}
    if not isinstance(saved, dict):
        raise CheckpointError(f"{path}: its 'config' holds no model settings")
    diff = {
        k: (saved.get(k), v) for k, v in model_config.items() if k in saved and saved.get(k) != v
    }
    if diff:
        raise CheckpointError(
            f"{path}: cannot resume, the checkpoint was trained with another model: "
            + ", ".join(f"model.{k}={a!r} (config asks {b!r})" for k, (a, b) in diff.items())
            + "; resume with the run's own config or start a new run (--force or another --out)"
        )


# what a resumed run takes from its checkpoint, not from the config: Adam's settings (its
# param_groups) and the schedule's (StepSchedule.load_state_dict)
RESUMED_OPTIM = ("lr", "betas", "eps", "weight_decay", "milestones", "gamma")


def check_resume_optim(state: dict[str, Any], optim: dict[str, Any], path: Path) -> None:
    """CheckpointError when the config asks for other optimiser settings than the checkpoint
    holds: a resume restores the checkpoint's (as a changed model is refused, so is this)."""
    saved = state.get("config", {})
    saved = saved.get("optim") if isinstance(saved, dict) else None
    if not isinstance(saved, dict):
        return  # a checkpoint that recorded no optimiser settings: nothing to compare
    diff = [
        (k, saved[k], optim[k]) for k in RESUMED_OPTIM if k in saved and saved[k] != optim.get(k)
    ]
    if diff:
        asked = ", ".join(
            f"optim.{k}={a!r} in the checkpoint (config asks {b!r})" for k, a, b in diff
        )
        raise CheckpointError(
            f"{path}: cannot resume with other optimiser settings: {asked}; a resumed run keeps "
            "its optimiser's: resume without the change, or start a new run from these weights "
            "(--set train.init_from=CHECKPOINT, another --out)"
        )


def check_resume_loss(state: dict[str, Any], config: dict[str, Any], path: Path) -> None:
    """CheckpointError when the config asks for other loss weights than the checkpoint's run
    trained with: the objective is the run's, as its optimiser settings are."""
    saved = state.get("config")
    diff = _changed(saved if isinstance(saved, dict) else {}, config, "loss", config["loss"])
    if diff:
        asked = ", ".join(f"{k}={a!r} in the checkpoint (config asks {b!r})" for k, a, b in diff)
        raise CheckpointError(
            f"{path}: cannot resume with other loss weights: {asked}; a resumed run keeps its "
            "objective: resume without the change, or start a new run from these weights "
            "(--set train.init_from=CHECKPOINT, another --out)"
        )


def resume_changes(state: dict[str, Any], config: dict[str, Any]) -> dict[str, list[Any]]:
    """Every setting the resumed run takes from the config where the checkpoint's run had
    another (those a resume may change: epochs, max_steps, bptt, workers, ...):
    ``{"section.key": [checkpoint's, now]}``, for the log's ``start`` event."""
    saved = state.get("config")
    saved = saved if isinstance(saved, dict) else {}
    changed: dict[str, list[Any]] = {}
    for section, values in config.items():
        if isinstance(values, dict):
            for key, old, new in _changed(saved, config, section, values):
                changed[key] = [old, new]
    return changed


# what fixes where a resumed run goes on: it continues epoch E at batch B of the epoch's
# shuffled order of clips, so B must count batches of the same global size, the order must be
# the same shuffle (and each clip the same frames and crop: the seed draws them), and each
# index the same clip. The clip list is compared as a digest (flowgru.train.data.clip_list);
# these data settings are named when it differs, and compared by name where a checkpoint holds
# no digest. Harmless, so applied: the process count (each step's global batch is the same
# clips whatever the split: DistributedSampler deals index i of the shuffle to rank i mod W),
# train.epochs and max_steps (where the run ends), bptt (updates per batch, not batches),
# data.crop, flow and workers (what a clip's frames look like, not which frames).
RESUMED_POSITION = ("batch_size", "seed")
CLIP_SETTINGS = (
    "kind",
    "root",
    "split",
    "gt",
    "gt_root",
    "clip_length",
    "chunk_size",
    "frame_offset",
    "samples",
)


def _changed(saved: dict, asked: dict, section: str, keys) -> list[tuple[str, Any, Any]]:
    stored = saved.get(section)
    if not isinstance(stored, dict):
        return []
    now = asked.get(section, {})
    return [
        (f"{section}.{k}", stored[k], now.get(k))
        for k in keys
        if k in stored and stored[k] != now.get(k)
    ]


def check_resume_position(
    state: dict[str, Any], config: dict[str, Any], clips: dict[str, Any] | None, path: Path
) -> None:
    """CheckpointError when the config (or the data) changes which clips the checkpoint's epoch
    visits or how its position is counted: a resume would skip or repeat clips of the epoch.
    ``config``: the run's ``Config.to_dict()``; ``clips``: ``clip_list`` of its dataset."""
    saved = state.get("config")
    saved = saved if isinstance(saved, dict) else {}
    diff = [
        f"{k}={a!r} in the checkpoint (config asks {b!r})"
        for k, a, b in _changed(saved, config, "train", RESUMED_POSITION)
    ]
    named = _changed(saved, config, "data", CLIP_SETTINGS)
    stored = state.get("clips")
    if isinstance(stored, dict) and clips is not None:
        if stored != clips:  # the same clips under other settings (a moved root) resume
            was, now = stored.get("count"), clips["count"]
            counts = f" ({was} clips in the checkpoint's run, {now} now)" if was != now else ""
            if named:
                diff += [f"{k}={a!r} in the checkpoint (config asks {b!r})" for k, a, b in named]
                diff[-1] += counts
            else:
                root = config.get("data", {}).get("root")
                diff.append(f"data.root={root!r} holds other clips than when the run began{counts}")
    else:  # a checkpoint from before the clip list: the settings by name
        diff += [f"{k}={a!r} in the checkpoint (config asks {b!r})" for k, a, b in named]
    if diff:
        raise CheckpointError(
            f"{path}: cannot resume with another order of clips: {', '.join(diff)}; a resumed "
            "run goes on inside its epoch at the batch it stopped at, so clips would be "
            "skipped or repeated: resume without the change, or start a new run from these "
            "weights (--set train.init_from=CHECKPOINT, another --out)"
        )
