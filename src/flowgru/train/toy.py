"""A procedural clip dataset: a textured, depth-mapped canvas translating across the frame.

Each clip has its own smooth random texture and depth map (both periodic, so that a circular
shift is exact) and its own integer velocity (vx, vy) in pixels per frame. Frame t is the
canvas rolled by t·v; the backward flow of every frame (into the one before) is therefore
exactly -v, and the depth moves with the texture. Clips are a pure function of
(seed, epoch, index), so any process, worker or resumed run draws the same ones.
``with_depth=False`` (``data.gt: none``) gives clips without ground truth (all zeros).

Items follow the training clip contract of ``flowgru.data.clips``: ``frames`` L×3×H×W in
[0, 1], ``flows`` L×2×H×W (``flows[0]`` zero), ``depth`` L×1×H×W metres (0 = invalid).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch.utils.data import Dataset


class ToyClips(Dataset):
    def __init__(
        self,
        samples: int = 64,
        clip_length: int = 5,
        size: tuple[int, int] = (32, 64),
        seed: int = 0,
        max_speed: int = 2,
        invalid_fraction: float = 0.3,
        with_depth: bool = True,
    ) -> None:
        self.samples = int(samples)
        self.clip_length = int(clip_length)
        self.size = (int(size[0]), int(size[1]))
        self.seed = int(seed)
        self.max_speed = int(max_speed)
        self.invalid_fraction = float(invalid_fraction)
        self.with_depth = bool(with_depth)
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return self.samples

    def _smooth(self, g: torch.Generator, channels: int, cells: int) -> torch.Tensor:
        """A periodic smooth random field of ``self.size`` (bicubic of a wrapped grid)."""
        h, w = self.size
        grid = torch.rand(1, channels, cells, cells * max(1, w // h), generator=g)
        wrapped = F.pad(grid, (2, 2, 2, 2), mode="circular")
        ch, cw = grid.shape[-2:]
        up = F.interpolate(
            wrapped, scale_factor=(h / ch, w / cw), mode="bicubic", align_corners=False
        )
        oy, ox = round(2 * h / ch), round(2 * w / cw)
        return up[0, :, oy : oy + h, ox : ox + w]

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        g = torch.Generator().manual_seed(
            (self.seed * 1_000_003 + self.epoch * 10_007 + int(index)) % (2**63)
        )
        h, w = self.size
        texture = 0.6 * self._smooth(g, 3, 8) + 0.4 * self._smooth(g, 3, 3)
        texture = texture.clamp(0, 1)
        depth = 4.0 + 26.0 * self._smooth(g, 1, 2).clamp(0, 1)
        valid = torch.rand(1, h, w, generator=g) > self.invalid_fraction
        if not self.with_depth:
            valid = torch.zeros_like(valid)
        speeds = torch.randint(-self.max_speed, self.max_speed + 1, (2,), generator=g)
        vx, vy = int(speeds[0]), int(speeds[1])
        if vx == 0 and vy == 0:
            vx = 1
        frames, depths, flows = [], [], []
        for t in range(self.clip_length):
            shift = (t * vy, t * vx)
            frames.append(torch.roll(texture, shift, dims=(1, 2)))
            depths.append(torch.roll(depth * valid, shift, dims=(1, 2)))
            flow = torch.empty(2, h, w)
            flow[0].fill_(-vx)
            flow[1].fill_(-vy)
            flows.append(flow if t > 0 else torch.zeros(2, h, w))
        return {
            "frames": torch.stack(frames).float(),
            "flows": torch.stack(flows).float(),
            "depth": torch.stack(depths).float(),
        }
