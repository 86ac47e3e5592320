"""Pictures of maps for people: depth and flow as RGB images (H×W×3 uint8)."""

from __future__ import annotations

import numpy as np
import torch


def depth_image(depth: torch.Tensor) -> np.ndarray:
    """H×W depth → H×W×3 uint8 (inverse depth, normalised, a blue-to-yellow ramp)."""
    inv = 1.0 / depth.float().clamp_min(1e-3)
    lo, hi = torch.quantile(inv.flatten(), 0.02), torch.quantile(inv.flatten(), 0.98)
    x = ((inv - lo) / (hi - lo).clamp_min(1e-6)).clamp(0, 1).cpu().numpy()
    rgb = np.stack([x, x**0.5 * 0.9, (1 - x) * 0.8 + 0.2 * x], axis=-1)
    return (rgb * 255).astype(np.uint8)


def flow_image(flow: torch.Tensor) -> np.ndarray:
    """2×H×W flow → H×W×3 uint8: hue = direction, saturation = magnitude (max-normalised)."""
    u, v = flow[0].float().cpu().numpy(), flow[1].float().cpu().numpy()
    mag = np.hypot(u, v)
    hue = (np.arctan2(-v, -u) / (2 * np.pi) + 0.5) * 6.0
    sat = np.clip(mag / max(float(mag.max()), 1e-6), 0, 1)
    i = np.floor(hue).astype(int) % 6
    f = hue - np.floor(hue)
    p, q, t = 1 - sat, 1 - sat * f, 1 - sat * (1 - f)
    one = np.ones_like(sat)
    table = [(one, t, p), (q, one, p), (p, one, t), (p, q, one), (t, p, one), (one, p, q)]
    rgb = np.zeros((*sat.shape, 3))
    for k, (r, g, b) in enumerate(table):
        m = i == k
        rgb[m] = np.stack([r[m], g[m], b[m]], axis=-1)
    return (rgb * 255).astype(np.uint8)
