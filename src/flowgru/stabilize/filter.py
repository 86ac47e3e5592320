"""A causal, training-free temporal filter for any per-frame depth sequence.

For frame t with the method's depth D^t, the frame I^t and the backward flow O of frame t
(into t−1), and the previous output S^{t−1} with its frame I^{t−1}:

1. warp: S̄ = W(S^{t−1}; O), Ī = W(I^{t−1}; O) (bilinear backward warp, as the paper's eq. 2);
2. scale: s = median(D^t / S̄) over the pixels the flow explains (photometric confidence
   above one half); the warped history is brought to the new frame's scale, S̄ ← s·S̄, so
   that a per-frame model's scale changes (and the depth change of the scene as the camera
   moves) do not leak through the blend, and the output never drifts from the input's scale;
3. confidence, as the paper's M (photometric) times a depth agreement term:
       M = exp(−‖I^t − Ī‖₁ / σ_I)  (RGB in [0, 255], channel sum)
       A = exp(−(log D^t − log S̄)² / σ_D²)
   and 0 where the flow leaves the image;
4. blend: S^t = w·S̄ + (1 − w)·D^t with w = w_max · M · A; a pixel without depth in D^t
   (0: a method's invalid pixel, a zero disparity) stays 0, "no depth", in S^t.

Where the history agrees with the new frame (static, well-tracked, similar depth) the output
is a running average along the flow's trajectories, which removes flicker; where it does not
(occlusions, moving objects, a wrong flow, true depth changes) the new frame wins. The state
is one depth map and one frame: memory does not grow with the stream.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from flowgru.errors import DataError


@dataclass
class StabilizerParams:
    # chosen on two tuning drives (synthetic seeds 500-501, not the evaluation drives): the
    # largest depth tolerance before the TDT gain flattens, accuracy not worse than the input
    w_max: float = 0.95
    sigma_photo: float = 48.0
    sigma_depth: float = 1.0
    scale_sample: int = 4  # every n-th pixel in each direction for the scale median

    def to_dict(self) -> dict:
        return dict(vars(self))


def _grid(height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    xs = np.broadcast_to(np.arange(width, dtype=np.float32)[None, :], (height, width))
    ys = np.broadcast_to(np.arange(height, dtype=np.float32)[:, None], (height, width))
    return xs, ys


class DepthStabilizer:
    """``step(depth, rgb, flow) -> stabilised depth``; ``reset()`` starts a new shot."""

    def __init__(self, params: StabilizerParams | None = None) -> None:
        self.params = params or StabilizerParams()
        self._grid: tuple[np.ndarray, np.ndarray] | None = None
        self.reset()

    def reset(self) -> None:
        self._prev: np.ndarray | None = None
        self._prev_rgb: np.ndarray | None = None

    @property
    def primed(self) -> bool:
        return self._prev is not None

    def _coords(self, flow: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        h, w = flow.shape[:2]
        if self._grid is None or self._grid[0].shape != (h, w):
            self._grid = _grid(h, w)
        gx, gy = self._grid
        return gx + flow[..., 0], gy + flow[..., 1]

    def step(self, depth: np.ndarray, rgb: np.ndarray, flow: np.ndarray | None) -> np.ndarray:
        """Stabilised H×W float32 depth of the next frame; ``flow`` None starts a new shot."""
        depth = np.asarray(depth, dtype=np.float32)
        if depth.shape != rgb.shape[:2]:
            raise DataError(
                f"depth map is {depth.shape[1]}x{depth.shape[0]}, its frame "
                f"{rgb.shape[1]}x{rgb.shape[0]}"
            )
        if flow is None or self._prev is None or self._prev.shape != depth.shape:
            out = depth.copy()
        else:
            out = self._blend(depth, rgb, flow)
        self._prev, self._prev_rgb = out, rgb
        return out

    def _blend(self, depth: np.ndarray, rgb: np.ndarray, flow: np.ndarray) -> np.ndarray:
        p = self.params
        h, w = depth.shape
        xs, ys = self._coords(flow)
        warped = cv2.remap(self._prev, xs, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        warped_rgb = cv2.remap(
            self._prev_rgb, xs, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        )
        # ‖I^t − Ī‖₁ (channel sum) with OpenCV's per-channel kernels (numpy's sum over the
        # channel axis costs ten times more at 640×272)
        r, g, b = cv2.split(cv2.absdiff(rgb, warped_rgb))
        diff = cv2.add(cv2.add(r, g, dtype=cv2.CV_32F), b, dtype=cv2.CV_32F)
        photo = cv2.exp(diff * np.float32(-1.0 / p.sigma_photo))
        inside = (xs >= 0) & (xs <= w - 1) & (ys >= 0) & (ys <= h - 1)
        photo *= inside
        if not self._prev.all():  # no blend where the warp reads a history without depth
            holes = (self._prev <= 0).astype(np.float32)
            photo *= (
                cv2.remap(holes, xs, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE) == 0
            )
        safe_prev = np.maximum(warped, np.float32(1e-6))
        safe_depth = np.maximum(depth, np.float32(1e-6))
        n = max(1, int(p.scale_sample))
        sel = photo[::n, ::n] > 0.5  # pixels without depth (0) in either map tell no scale
        sel &= (depth[::n, ::n] > 0) & (warped[::n, ::n] > 0)
        if sel.sum() >= 16:
            scale = float(np.median(safe_depth[::n, ::n][sel] / safe_prev[::n, ::n][sel]))
        else:
            scale = float(np.median(safe_depth[::n, ::n]) / np.median(safe_prev[::n, ::n]))
        aligned = safe_prev * np.float32(scale)
        log_ratio = cv2.log(safe_depth / aligned)
        agree = cv2.exp(log_ratio * log_ratio * np.float32(-1.0 / (p.sigma_depth**2)))
        weight = np.float32(p.w_max) * photo * agree
        blended = depth + weight * (aligned - depth)
        return np.where(depth > 0, blended, np.float32(0))  # no depth in, no depth out
