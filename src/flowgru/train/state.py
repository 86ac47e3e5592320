"""What a training run is at any moment: the network, the optimiser, the schedule and the
position (epoch, batch in epoch, step, optimiser updates); its checkpoints and resumption."""

from __future__ import annotations

import os
import random
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from flowgru.model import FlowGRU
from flowgru.train import checkpoint as ckpt
from flowgru.train import distributed as dist_utils
from flowgru.train.config import Config
from flowgru.train.schedule import StepSchedule


def seed_everything(seed: int, deterministic: bool | str | None = None) -> None:
    """Seed Python, NumPy and torch (every device). ``deterministic`` is accepted for older
    callers and ignored: :func:`apply_determinism` sets the algorithms, once per run."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def apply_determinism(setting: bool | str, device: torch.device) -> dict[str, Any]:
    """``train.deterministic`` on ``device``, and what it guarantees there (for the log).

    ``auto`` is on on the CPU and off on CUDA. On: deterministic algorithms
    (``use_deterministic_algorithms``, warning where an op has none), cuDNN deterministic and
    not autotuned. Off: PyTorch's defaults, and cuDNN autotuned on CUDA (a run's crops keep
    one size). On the CPU a run is bit-identical to its rerun and to a killed-and-resumed run
    (same machine, same threads). On CUDA it is not either way: ``grid_sample``'s backward
    (the memory's warp, the photometric loss) accumulates with atomics, so gradients differ
    in the last bits from run to run and deterministic mode only costs speed there."""
    on = setting if isinstance(setting, bool) else device.type != "cuda"
    if on:
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
        torch.use_deterministic_algorithms(True, warn_only=True)
    else:
        torch.use_deterministic_algorithms(False)
    cuda = device.type == "cuda"
    torch.backends.cudnn.deterministic = on
    torch.backends.cudnn.benchmark = cuda and not on
    if not cuda:
        holds = "bit-identical reruns and resumes (same machine and thread count)"
    else:
        holds = (
            "reruns and resumes agree to rounding, not bit for bit: grid_sample's backward is "
            "nondeterministic on CUDA"
        )
    return {
        "deterministic": on,
        "cudnn_benchmark": torch.backends.cudnn.benchmark if cuda else None,
        "reproducibility": holds,
    }


def apply_tf32(setting: bool | str, precision: str, device: torch.device) -> bool | None:
    """``train.tf32`` on a CUDA ``device`` (``auto``: off for fp32, on for bf16); whether fp32
    work runs as TF32 there (None on the CPU, where nothing is set)."""
    from flowgru.fast import capability

    if device.type != "cuda":
        return None
    capability.set_tf32(capability.tf32_default(precision) if setting == "auto" else setting)
    return capability.tf32_in_use(device)


@dataclass
class TrainState:
    net: FlowGRU
    optimizer: torch.optim.Optimizer
    schedule: StepSchedule
    epoch: int = 1
    batch: int = 0  # batches of ``epoch`` already done
    step: int = 0
    updates: int = 0
    settings: dict[str, Any] = field(default_factory=dict)  # device numerics, for the log
    clips: dict[str, Any] | None = None  # the dataset's clip list (train.data.clip_list)
    resume_changes: dict[str, list[Any]] = field(default_factory=dict)  # setting: [was, now]

    @classmethod
    def build(cls, cfg: Config, device: torch.device) -> TrainState:
        """A fresh network (initialised from the seed), Adam and the step schedule."""
        t = cfg.train
        settings = apply_determinism(t.deterministic, device)
        settings["tf32"] = apply_tf32(t.tf32, t.precision, device)
        seed_everything(t.seed)  # same weights on every rank
        net = FlowGRU(cfg.model).to(device)
        if cfg.train.channels_last:  # oneDNN's native layout: faster convs, same results
            net = net.to(memory_format=torch.channels_last)
        o = cfg.optim
        optimizer = torch.optim.Adam(
            net.parameters(), lr=o.lr, betas=tuple(o.betas), eps=o.eps, weight_decay=o.weight_decay
        )
        schedule = StepSchedule(optimizer, o.lr, o.milestones, o.gamma)
        return cls(net, optimizer, schedule, settings=settings)

    def payload(self, cfg: Config, info: dist_utils.DistInfo, rngs: list) -> dict[str, Any]:
        return {
            "model": self.net.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "schedule": self.schedule.state_dict(),
            "rng": rngs,
            "position": {
                "epoch": self.epoch,
                "batch": self.batch,
                "step": self.step,
                "updates": self.updates,
            },
            "config": cfg.to_dict(),
            "clips": self.clips,
            "world_size": info.world_size,
        }

    def restore(
        self, path: Path, cfg: Config, info: dist_utils.DistInfo, batches_per_epoch: int
    ) -> None:
        """Continue from the checkpoint ``path`` (its weights, optimiser, position and RNG)."""
        state = ckpt.load_checkpoint(path)
        ckpt.check_resume_config(state, cfg.model.to_dict(), Path(path))
        ckpt.check_resume_optim(state, cfg.to_dict()["optim"], Path(path))  # kept, not applied
        ckpt.check_resume_position(state, cfg.to_dict(), self.clips, Path(path))  # no skips
        ckpt.check_resume_loss(state, cfg.to_dict(), Path(path))  # the run's objective
        self.resume_changes = ckpt.resume_changes(state, cfg.to_dict())  # in the log
        from flowgru.weights import check_state

        check_state(self.net, state.get("model"), str(path))  # kinds, shapes, finite: no cast
        self.net.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.schedule.load_state_dict(state["schedule"])
        pos = state["position"]
        self.epoch, self.batch = pos["epoch"], pos["batch"]
        self.step, self.updates = pos["step"], pos["updates"]
        if self.batch >= batches_per_epoch:
            self.epoch, self.batch = self.epoch + 1, 0
        rngs = state.get("rng") or []
        if state.get("world_size") == info.world_size and info.rank < len(rngs):
            ckpt.set_rng_state(rngs[info.rank], info.device)
        else:
            t = cfg.train
            seed_everything(t.seed + 7919 * self.step + info.rank)

    def save(self, ckpt_dir: Path, cfg: Config, info: dist_utils.DistInfo) -> Path | None:
        """A checkpoint of this position (rank 0 writes it; every rank gives its RNG state)."""
        rngs = dist_utils.all_gather_object(ckpt.rng_state(info.device), info)
        if not info.is_main:
            return None
        path = ckpt.save_checkpoint(
            ckpt_dir / ckpt.checkpoint_name(self.step), self.payload(cfg, info, rngs)
        )
        ckpt.prune(ckpt_dir, cfg.train.keep_last)
        return path
