"""What a training run writes for people: JSON lines, TensorBoard, running means."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from flowgru.viz import depth_image, flow_image


class RunLog:
    """JSON lines (rank 0) and TensorBoard scalars and images."""

    def __init__(self, out_dir: Path, enabled: bool, tensorboard: bool) -> None:
        self.enabled = enabled
        self.file = open(out_dir / "log.jsonl", "a", encoding="utf-8") if enabled else None
        self.tb = None
        if enabled and tensorboard:
            # TensorBoard loads TensorFlow where it is installed, whose C++ logging printed
            # three lines (absl, CPU features) on stderr before the first step; the user's
            # own setting wins
            os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
            from torch.utils.tensorboard import SummaryWriter

            self.tb = SummaryWriter(str(out_dir / "tb"))

    def event(self, event: str, **fields: Any) -> None:
        if self.file is None:
            return
        record = {"event": event, "time": round(time.time(), 3), **fields}
        self.file.write(json.dumps(record) + "\n")
        self.file.flush()

    def scalars(self, prefix: str, values: dict[str, float], step: int) -> None:
        if self.tb is not None:
            for k, v in values.items():
                self.tb.add_scalar(f"{prefix}/{k}", v, step)

    def image(self, tag: str, image: np.ndarray, step: int) -> None:
        if self.tb is not None:
            self.tb.add_image(tag, image, step, dataformats="HWC")

    def samples(self, outputs: list, frames: torch.Tensor, step: int) -> None:
        """The last frame's depth and refined flow of the first clip, and its input frame."""
        if self.tb is None or not outputs:
            return
        depth, flow = outputs[-1]
        self.image("sample/depth", depth_image(depth[0, 0]), step)
        self.image("sample/refined_flow", flow_image(flow[0]), step)
        rgb = (frames[0, -1].permute(1, 2, 0).cpu().numpy() * 255).astype(np.uint8)
        self.image("sample/frame", rgb, step)

    def close(self) -> None:
        if self.file is not None:
            self.file.close()
        if self.tb is not None:
            self.tb.close()


class Meter:
    """Running sums of the loss terms, the frames and the time since the last report. The
    sums stay on the terms' device: ``means`` reads them back, once per report (one host
    sync at the logging interval, none per update)."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.sums: dict[str, Any] = {}
        self.updates, self.frames, self.seconds = 0, 0, 0.0

    def add_terms(self, terms: dict[str, Any]) -> None:
        for k, v in terms.items():
            v = v.detach() if isinstance(v, torch.Tensor) else v
            self.sums[k] = self.sums[k] + v if k in self.sums else v
        self.updates += 1

    def means(self) -> dict[str, float]:
        if not self.sums:
            return {}
        keys = list(self.sums)
        values = [self.sums[k] for k in keys]
        if all(isinstance(v, torch.Tensor) for v in values):  # one read for all of them
            read = torch.stack([v.reshape(()).double() for v in values]).tolist()
        else:
            read = [float(v) for v in values]
        return {k: v / max(self.updates, 1) for k, v in zip(keys, read)}

    def frames_per_second(self) -> float:
        return self.frames / max(self.seconds, 1e-9)
