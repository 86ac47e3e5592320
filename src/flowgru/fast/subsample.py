"""A stride-1 conv evaluated at every 2nd pixel only, as a stride-2 conv (the same values)."""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F


def check_subsampled(conv: nn.Conv2d, same_padding: bool) -> None:
    """Refuse a strided or 'SAME'-padded conv for :func:`conv_subsampled`."""
    if same_padding or conv.stride != (1, 1) or not isinstance(conv.padding, tuple):
        raise ValueError("subsampled() needs a stride-1 conv with symmetric padding")


def conv_subsampled(
    conv: nn.Conv2d, x: torch.Tensor, relu: bool, same_padding: bool
) -> torch.Tensor:
    """``conv`` (+ ReLU) of ``x`` at every 2nd pixel from the top-left, as a stride-2 conv: a
    quarter of the work where only those pixels are read (stride-1, symmetric padding only)."""
    check_subsampled(conv, same_padding)
    y = F.conv2d(x, conv.weight, conv.bias, 2, conv.padding, conv.dilation, conv.groups)
    return F.relu(y, inplace=not torch.is_grad_enabled()) if relu else y
