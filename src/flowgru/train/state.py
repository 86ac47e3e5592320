"""What a training run is at any moment: the network, the optimiser, the schedule and the
position (epoch, batch in epoch, step, optimiser updates); its checkpoints and resumption."""

from __future__ import annotations

import os
import random
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from flowgru.model import FlowGRU
from flowgru.train import checkpoint as ckpt
from flowgru.train import distributed as dist_utils
from flowgru.train.config import Config
from flowgru.train.schedule import StepSchedule


def seed_everything(seed: int, deterministic: bool = True) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)
    if deterministic:
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
        torch.use_deterministic_algorithms(True, warn_only=True)
        torch.backends.cudnn.benchmark = False


@dataclass
class TrainState:
    net: FlowGRU
    optimizer: torch.optim.Optimizer
    schedule: StepSchedule
    epoch: int = 1
    batch: int = 0  # batches of ``epoch`` already done
    step: int = 0
    updates: int = 0

    @classmethod
    def build(cls, cfg: Config, device: torch.device) -> TrainState:
        """A fresh network (initialised from the seed), Adam and the step schedule."""
        seed_everything(cfg.train.seed, cfg.train.deterministic)  # same weights on every rank
        net = FlowGRU(cfg.model).to(device)
        if cfg.train.channels_last:  # oneDNN's native layout: faster convs, same results
            net = net.to(memory_format=torch.channels_last)
        o = cfg.optim
        optimizer = torch.optim.Adam(
            net.parameters(), lr=o.lr, betas=tuple(o.betas), eps=o.eps, weight_decay=o.weight_decay
        )
        return cls(net, optimizer, StepSchedule(optimizer, o.lr, o.milestones, o.gamma))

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
            "world_size": info.world_size,
        }

    def restore(
        self, path: Path, cfg: Config, info: dist_utils.DistInfo, batches_per_epoch: int
    ) -> None:
        """Continue from the checkpoint ``path`` (its weights, optimiser, position and RNG)."""
        state = ckpt.load_checkpoint(path)
        ckpt.check_resume_config(state, cfg.model.to_dict(), Path(path))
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
            seed_everything(t.seed + 7919 * self.step + info.rank, t.deterministic)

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
