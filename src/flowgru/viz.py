"""Pictures of maps for people: depth and flow as RGB images (H×W×3 uint8)."""

from __future__ import annotations

import cv2
import numpy as np
import torch


def colour_inverse(
    inverse: np.ndarray, lo: float, hi: float, colormap: int = cv2.COLORMAP_MAGMA
) -> np.ndarray:
    """Inverse depth between ``lo`` and ``hi`` through a colour map (magma: near is bright)."""
    scaled = (inverse - lo) * (255.0 / max(hi - lo, 1e-6))
    index = np.clip(scaled, 0, 255).astype(np.uint8)
    return cv2.cvtColor(cv2.applyColorMap(index, colormap), cv2.COLOR_BGR2RGB)


def colour_depth(depth: np.ndarray, near: float, far: float) -> np.ndarray:
    """Depth in metres on a fixed range [near, far] (one range for a whole video, so colours
    do not flicker), as inverse depth through magma; pixels without depth (0) are black."""
    depth = np.asarray(depth, dtype=np.float32)
    rgb = colour_inverse(1.0 / np.maximum(depth, 1e-3), 1.0 / far, 1.0 / near)
    return np.where((depth > 0)[..., None], rgb, 0).astype(np.uint8)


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


class DepthColouriser:
    """Depth → H×W×3 uint8 RGB through a perceptual colour map (magma: near is bright).

    The map shows inverse depth normalised between robust percentiles (``low``, ``high``) of
    the frame; the range follows the frames slowly (exponential moving average with weight
    ``momentum`` on the old range) so that colours do not flicker from frame to frame.
    """

    def __init__(
        self,
        low: float = 2.0,
        high: float = 98.0,
        momentum: float = 0.9,
        colormap: int = cv2.COLORMAP_MAGMA,
        sample_stride: int = 4,
    ) -> None:
        self.low, self.high, self.momentum = low, high, momentum
        self.colormap = colormap
        self.stride = max(1, sample_stride)
        self.reset()

    def reset(self) -> None:
        self.range: tuple[float, float] | None = None

    def update(self, inverse: np.ndarray) -> tuple[float, float]:
        sample = inverse[:: self.stride, :: self.stride]
        lo, hi = (float(v) for v in np.percentile(sample, (self.low, self.high)))
        if self.range is not None:
            m = self.momentum
            lo = m * self.range[0] + (1 - m) * lo
            hi = m * self.range[1] + (1 - m) * hi
        self.range = (lo, hi)
        return self.range

    def __call__(self, depth: np.ndarray) -> np.ndarray:
        inverse = 1.0 / np.maximum(np.asarray(depth, dtype=np.float32), 1e-3)
        lo, hi = self.update(inverse)
        return colour_inverse(inverse, lo, hi, self.colormap)
