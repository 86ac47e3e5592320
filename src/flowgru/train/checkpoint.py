"""Trainer checkpoints: everything needed to continue a run exactly where it stopped.

A checkpoint ``ckpt_STEP.pt`` (STEP = batches done, 8 digits) is a dict with ``model``
(state_dict, without DDP's ``module.`` prefix), ``optimizer``, ``schedule``, ``rng`` (one
entry per rank: python, numpy, torch CPU and CUDA states), ``position`` (``epoch`` 1-based,
``batch`` = batches of that epoch already done, ``step`` = global batches, ``updates`` =
optimiser steps), ``config`` (the full training config dict) and ``world_size``.
``flowgru.model.checkpoint.load_model`` reads these files too (``model`` + ``config``).

Files are written atomically (temporary file + rename), so every ``ckpt_*.pt`` present is
complete; ``latest_checkpoint`` is the one with the highest step; ``prune`` keeps the last N.
"""

from __future__ import annotations

import os
import random
import re
from pathlib import Path
from typing import Any

import numpy as np
import torch

from flowgru.atomic import atomic_path
from flowgru.errors import CheckpointError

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


def rng_state() -> dict[str, Any]:
    state = {
        "python": random.getstate(),
        "numpy": np.random.get_state(),
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(path: str | os.PathLike, payload: dict[str, Any]) -> Path:
    """Write ``payload`` to ``path`` atomically."""
    path = Path(path)
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)
    return path


def load_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    path = Path(path)
    try:
        data = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # corrupt or foreign files raise many types
        raise CheckpointError(f"{path}: not a readable checkpoint ({exc})") from None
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
