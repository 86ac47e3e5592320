"""Halving maps for the 1/2 and 1/4 scales, the two ways the paper and the release do it."""

from __future__ import annotations

import torch
import torch.nn.functional as F

DOWNSAMPLE_MODES = ("subsample", "average")


def halve(x: torch.Tensor, mode: str = "subsample") -> torch.Tensor:
    """Halve an N×C×H×W map (H, W even).

    ``subsample``: every 2nd pixel from the top-left, which is what TF 1.4's bilinear resize
    does at exactly 1/2 (it samples dst · in/out with no half-pixel offset); ``average``:
    bilinear with half-pixel centres, which at exactly 1/2 is the 2×2 mean.
    """
    if mode == "subsample":
        return x[..., ::2, ::2]
    if mode == "average":
        return F.avg_pool2d(x, 2)
    raise ValueError(f"downsample mode must be one of {DOWNSAMPLE_MODES}, got {mode!r}")
