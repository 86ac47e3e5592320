"""Image operators used by the losses: SSIM and second-order finite differences."""

from __future__ import annotations

import torch
import torch.nn.functional as F

SSIM_C1 = 0.01**2
SSIM_C2 = 0.03**2


def ssim(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Per-pixel SSIM of N×C×H×W images from 3×3 mean pooling without padding.

    Returns N×C×(H−2)×(W−2): ((2μxμy + C1)(2σxy + C2)) / ((μx² + μy² + C1)(σx² + σy² + C2)),
    with C1 = 0.01², C2 = 0.03² (images in [0, 1]) and biased local (co)variances.
    """
    mu_x = F.avg_pool2d(x, 3, 1)
    mu_y = F.avg_pool2d(y, 3, 1)
    var_x = F.avg_pool2d(x * x, 3, 1) - mu_x**2
    var_y = F.avg_pool2d(y * y, 3, 1) - mu_y**2
    cov = F.avg_pool2d(x * y, 3, 1) - mu_x * mu_y
    numerator = (2 * mu_x * mu_y + SSIM_C1) * (2 * cov + SSIM_C2)
    denominator = (mu_x**2 + mu_y**2 + SSIM_C1) * (var_x + var_y + SSIM_C2)
    return numerator / denominator


def second_order_x(x: torch.Tensor) -> torch.Tensor:
    """x(i, j−1) − 2 x(i, j) + x(i, j+1), N×C×H×(W−2)."""
    return x[..., :, :-2] - 2 * x[..., :, 1:-1] + x[..., :, 2:]


def second_order_y(x: torch.Tensor) -> torch.Tensor:
    """x(i−1, j) − 2 x(i, j) + x(i+1, j), N×C×(H−2)×W."""
    return x[..., :-2, :] - 2 * x[..., 1:-1, :] + x[..., 2:, :]
