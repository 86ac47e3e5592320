"""How a prediction is brought to the ground truth's scale before it is scored.

- ``median-frame`` (the paper's protocol, the default): each frame's depth times
  median(gt) / median(pred) over its valid pixels (``accuracy.scale_prediction``);
- ``scale-video``: one scale ``s`` per video, least squares in disparity over every valid
  pixel of every frame with ground truth: ``s = Σ x·y / Σ x²`` with x the predicted disparity
  (1/depth for depth outputs) and y = 1/gt;
- ``scale-shift-video``: one scale and shift per video, ``min Σ (s·x + t − y)²`` in disparity
  (the alignment of Video Depth Anything's TAE and of relative depth benchmarks);
- ``vda-clip``: Video Depth Anything's accuracy fit (its ``eval.py``): one scale and shift per
  video over the valid pixels in the crop, the prediction floored at 1e-3 first, the target
  1/(gt + 1e-8); depth = clip(1 / max(s·p + t, 1e-3), 1e-3, cap) (``tae.VdaClipFit``);
- ``none``: the prediction as it is, for metric models.

The video fits accumulate five sums (Σx, Σy, Σx², Σxy, n), so they need constant memory and
one pass over the video. The aligned disparity ``s·x + t`` becomes depth ``1 / (s·x + t)``,
clamped to [min_depth, cap] (a disparity below 1/cap means beyond the cap).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flowgru.errors import DataError
from flowgru.evaluate.accuracy import resize_depth, valid_mask
from flowgru.evaluate.formats import to_disparity


@dataclass
class DisparityFit:
    """Running least-squares sums of ``y ≈ s·x + t`` (x predicted, y true disparity)."""

    sx: float = 0.0
    sy: float = 0.0
    sxx: float = 0.0
    sxy: float = 0.0
    n: int = 0

    def add(self, x: np.ndarray, y: np.ndarray) -> None:
        x = np.asarray(x, dtype=np.float64).ravel()
        y = np.asarray(y, dtype=np.float64).ravel()
        self.sx += float(x.sum())
        self.sy += float(y.sum())
        self.sxx += float(x @ x)
        self.sxy += float(x @ y)
        self.n += x.size

    def add_frame(
        self,
        pred: np.ndarray,
        gt: np.ndarray,
        kind: str,
        *,
        min_depth: float,
        cap: float,
        crop: str,
    ) -> None:
        """Add one frame's valid pixels (prediction resized to the ground truth's size)."""
        gt = np.asarray(gt, dtype=np.float32)
        disp = to_disparity(resize_depth(pred, gt.shape[0], gt.shape[1]), kind)
        mask = valid_mask(gt, min_depth=min_depth, cap=cap, crop=crop) & (disp > 0)
        self.add(disp[mask], 1.0 / gt[mask])

    def solve(self, shift: bool, where: str = "video") -> tuple[float, float]:
        """``(s, t)``: ``t = 0`` without ``shift``. DataError when the fit is degenerate."""
        if self.n == 0:
            raise DataError(f"{where}: no valid ground-truth pixel to fit the alignment on")
        if not shift:
            if not self.sxx > 0:
                raise DataError(f"{where}: the prediction is zero at every valid pixel")
            return self.sxy / self.sxx, 0.0
        det = self.n * self.sxx - self.sx * self.sx
        if not abs(det) > 1e-12 * max(self.n * self.sxx, 1e-300):
            raise DataError(
                f"{where}: the prediction is constant over the valid pixels; a scale and shift "
                "cannot be fitted (use --align scale-video or median-frame)"
            )
        s = (self.n * self.sxy - self.sx * self.sy) / det
        t = (self.sy - s * self.sx) / self.n
        return float(s), float(t)


def apply_disparity_fit(
    pred: np.ndarray, kind: str, scale: float, shift: float, *, min_depth: float, cap: float
) -> np.ndarray:
    """Depth ``1 / (s·x + t)`` of an aligned raw prediction, clamped to [min_depth, cap]."""
    disp = to_disparity(pred, kind).astype(np.float64) * scale + shift
    disp = np.maximum(disp, 1.0 / cap)
    return np.clip(1.0 / disp, min_depth, cap).astype(np.float32)
