"""The release's step learning-rate schedule, by epoch (1-based, as the paper counts).

With ``base_lr=1e-4``, ``milestones=[100, 140, 170]``, ``gamma=0.5``: 1e-4 for epochs 1-99,
5e-5 for 100-139, 2.5e-5 for 140-169 and 1.25e-5 from epoch 170 on.
"""

from __future__ import annotations

from bisect import bisect_right
from collections.abc import Sequence

import torch


def lr_at_epoch(epoch: int, base_lr: float, milestones: Sequence[int], gamma: float = 0.5) -> float:
    """Learning rate of 1-based ``epoch``: ``base_lr · gamma^(milestones passed)``."""
    if epoch < 1:
        raise ValueError(f"epochs are counted from 1, got {epoch}")
    return base_lr * gamma ** bisect_right(list(milestones), epoch)


class StepSchedule:
    """Sets the optimiser's learning rate at the start of each epoch.

    The rate depends on the epoch alone, so the state to resume is the current epoch.
    """

    def __init__(
        self,
        optimizer: torch.optim.Optimizer,
        base_lr: float,
        milestones: Sequence[int],
        gamma: float = 0.5,
    ) -> None:
        self.optimizer = optimizer
        self.base_lr = float(base_lr)
        self.milestones = list(milestones)
        self.gamma = float(gamma)
        self.epoch = 1
        self.set_epoch(1)

    def lr(self, epoch: int | None = None) -> float:
        return lr_at_epoch(
            self.epoch if epoch is None else epoch, self.base_lr, self.milestones, self.gamma
        )

    def set_epoch(self, epoch: int) -> float:
        """Enter 1-based ``epoch``; returns its learning rate."""
        self.epoch = int(epoch)
        lr = self.lr()
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        return lr

    def state_dict(self) -> dict:
        return {
            "base_lr": self.base_lr,
            "milestones": self.milestones,
            "gamma": self.gamma,
            "epoch": self.epoch,
        }

    def load_state_dict(self, state: dict) -> None:
        self.base_lr = float(state["base_lr"])
        self.milestones = list(state["milestones"])
        self.gamma = float(state["gamma"])
        self.set_epoch(int(state["epoch"]))
