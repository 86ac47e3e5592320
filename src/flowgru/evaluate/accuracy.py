"""Depth accuracy as in the paper's Table II: Eigen crops, median scaling and the Eigen metrics.

Everything here is a pure function of NumPy arrays so that training validation can call it on
maps held in memory.

Per frame (``frame_accuracy``):

1. the prediction is resized to the ground truth's size with bilinear interpolation
   (``cv2.INTER_LINEAR``, half-pixel centres); the authors' release instead resizes its own
   960×320 output back to the frame size before writing it, so predictions written at the
   frame size are not resized at all;
2. valid pixels are ``min_depth < gt < cap`` inside the crop (see ``crop_bounds``);
3. unless median scaling is off, the prediction is multiplied by
   ``median(gt[valid]) / median(pred[valid])``;
4. the prediction is clamped to ``[min_depth, cap]``;
5. Abs Rel, Sq Rel, RMSE, RMSE (log) and δ < 1.25, 1.25², 1.25³ are computed over the valid
   pixels.

Frames are averaged with equal weight (``mean_metrics``).

``protocol="official"`` is the authors' evaluation script: step 3's ratio is taken over every
pixel with ground truth in the whole frame (``gt > 0``: no crop, no cap), and step 4 clamps to
[1e-3, 80] whatever the cap; the metrics (step 5) still use the crop and the cap.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import cv2
import numpy as np

from flowgru.choices import CROPS
from flowgru.errors import DataError
from flowgru.evaluate.settings import EvalSettings, as_settings

ACCURACY_KEYS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")
OFFICIAL_CLAMP = (1e-3, 80.0)  # the authors' script clamps the scaled prediction to this

# Fractions of (height, height, width, width): first row, end row, first column, end column.
# Rows/columns are chosen as ``int(fraction * size)`` (truncation), end exclusive, as in the
# evaluation code commonly used for the Eigen split.
_CROP_FRACTIONS = {
    "garg": (0.40810811, 0.99189189, 0.03594771, 0.96405229),
    "eigen": (0.3324324, 0.91351351, 0.0359477, 0.96405229),
}


# Pixel crops of the video-depth benchmarks (Video Depth Anything's evaluation, after
# DepthCrafter): (top, bottom, left, right) where a negative bound counts from the end.
_CROP_PIXELS = {
    "scannet": (8, -8, 11, -11),  # ScanNet 640x480 depth -> 464x618
    "kitti-vda": (0, 374, 0, 1242),  # KITTI: rows 0:374, columns 0:1242
    "nyu": (45, 471, 41, 601),  # NYU-v2 640x480: rows 45:471, columns 41:601
}


# the ground-truth sizes each pixel crop is drawn for (height range, width range): KITTI's
# frames are 370-376 x 1224-1242
_CROP_SIZES = {
    "scannet": ((480, 480), (640, 640)),
    "nyu": ((480, 480), (640, 640)),
    "kitti-vda": ((370, 376), (1224, 1242)),
}


def foreign_crop_note(crop: str, height: int, width: int) -> str | None:
    """What to say when a pixel crop meets ground truth of another size than it is drawn
    for (``nyu`` on 128x64 maps keeps rows 45:64: an arbitrary box); None where it fits or
    ``crop`` is a fraction of the frame."""
    if crop not in _CROP_SIZES:
        return None
    (h0, h1), (w0, w1) = _CROP_SIZES[crop]
    if h0 <= height <= h1 and w0 <= width <= w1:
        return None
    top, bottom, left, right = crop_bounds(height, width, crop)
    drawn = "640x480" if crop != "kitti-vda" else "KITTI-size (1242x375)"
    return (
        f"--crop {crop} is a pixel box drawn for {drawn} ground truth; this ground truth is "
        f"{width}x{height}, of which it keeps rows {top}:{bottom}, columns {left}:{right} "
        "(another --crop, e.g. none or garg, fits other sizes)"
    )


def crop_bounds(height: int, width: int, crop: str = "garg") -> tuple[int, int, int, int]:
    """Return ``(top, bottom, left, right)``: the crop is ``rows top:bottom, cols left:right``.

    Bounds are ``int(f * size)`` in float64 with the fractions above, end exclusive. For
    example, the Garg crop keeps rows 153..370 and columns 44..1196 (inclusive) of a 375×1242
    frame and rows 153..371, columns 44..1195 of a 376×1241 frame; the Eigen crop keeps rows
    124..341 / columns 44..1196 at 375×1242 and rows 124..342 / columns 44..1195 at 376×1241.
    ``"none"`` keeps the whole frame. The pixel crops (``scannet``: 8 rows and 11 columns
    off each side; ``kitti-vda``: rows 0:374, columns 0:1242; ``nyu``: rows 45:471, columns
    41:601) are Python slices of the ground truth's pixels.
    """
    if crop == "none":
        return 0, int(height), 0, int(width)
    if crop in _CROP_PIXELS:  # of another size than drawn for: foreign_crop_note
        bounds = _CROP_PIXELS[crop]
        sizes = (height, height, width, width)
        t, b, left, r = (int(v) + n if v < 0 else min(int(v), n) for v, n in zip(bounds, sizes))
        if not (b > t and r > left):
            raise DataError(f"a {width}x{height} map is too small for the {crop!r} crop")
        return t, b, left, r
    if crop not in _CROP_FRACTIONS:
        raise DataError(f"unknown crop {crop!r}; expected one of {', '.join(CROPS)}")
    ft, fb, fl, fr = _CROP_FRACTIONS[crop]
    return (int(ft * height), int(fb * height), int(fl * width), int(fr * width))


def crop_mask(height: int, width: int, crop: str = "garg") -> np.ndarray:
    """Boolean H×W mask that is True inside the crop."""
    top, bottom, left, right = crop_bounds(height, width, crop)
    mask = np.zeros((height, width), dtype=bool)
    mask[top:bottom, left:right] = True
    return mask


def valid_mask(
    gt: np.ndarray, *, min_depth: float = 1e-3, cap: float = 80.0, crop: str = "garg"
) -> np.ndarray:
    """Pixels that count: ``min_depth < gt < cap`` inside the crop (NaN ground truth never)."""
    gt = np.asarray(gt)
    with np.errstate(invalid="ignore"):
        mask = (gt > min_depth) & (gt < cap)
    return mask & crop_mask(gt.shape[0], gt.shape[1], crop)


def resize_depth(depth: np.ndarray, height: int, width: int) -> np.ndarray:
    """Bilinear resize (``cv2.INTER_LINEAR``, half-pixel centres) of an H×W depth map."""
    depth = np.asarray(depth, dtype=np.float32)
    if depth.shape == (height, width):
        return depth
    return cv2.resize(depth, (int(width), int(height)), interpolation=cv2.INTER_LINEAR)


def check_prediction(pred: np.ndarray, name: str = "prediction") -> np.ndarray:
    """Validate an H×W prediction (finite, not all zero); return it as float32."""
    pred = np.asarray(pred)
    if pred.ndim != 2:
        raise DataError(f"{name}: expected an H×W depth map, got shape {pred.shape}")
    pred = pred.astype(np.float32, copy=False)
    if not np.all(np.isfinite(pred)):
        bad = int(np.count_nonzero(~np.isfinite(pred)))
        raise DataError(f"{name}: prediction contains {bad} NaN/Inf values")
    if not np.any(pred > 0):
        raise DataError(f"{name}: prediction is all zero (or negative); nothing to evaluate")
    return pred


def median_scale_ratio(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray) -> float:
    """``median(gt[mask]) / median(pred[mask])`` (pred and gt of the same size)."""
    med_pred = float(np.median(pred[mask]))
    if not med_pred > 0:
        raise DataError(
            "median of the prediction over the valid ground-truth pixels is "
            f"{med_pred:g}; cannot median-scale"
        )
    return float(np.median(gt[mask])) / med_pred


def compute_errors(gt: np.ndarray, pred: np.ndarray) -> dict[str, float]:
    """Eigen metrics over matching 1-D arrays of valid ground truth and (positive) prediction.

    ``abs_rel = mean(|gt - pred| / gt)``, ``sq_rel = mean((gt - pred)^2 / gt)``,
    ``rmse = sqrt(mean((gt - pred)^2))``, ``rmse_log = sqrt(mean((ln gt - ln pred)^2))``,
    ``a_k = mean(max(gt / pred, pred / gt) < 1.25^k)``.
    """
    gt = np.asarray(gt, dtype=np.float64).ravel()
    pred = np.asarray(pred, dtype=np.float64).ravel()
    if gt.size == 0:
        raise ValueError("compute_errors: no valid pixels")
    thresh = np.maximum(gt / pred, pred / gt)
    diff = gt - pred
    return {
        "abs_rel": float(np.mean(np.abs(diff) / gt)),
        "sq_rel": float(np.mean(diff**2 / gt)),
        "rmse": float(np.sqrt(np.mean(diff**2))),
        "rmse_log": float(np.sqrt(np.mean((np.log(gt) - np.log(pred)) ** 2))),
        "a1": float(np.mean(thresh < 1.25)),
        "a2": float(np.mean(thresh < 1.25**2)),
        "a3": float(np.mean(thresh < 1.25**3)),
    }


def scale_prediction(
    pred: np.ndarray,
    gt: np.ndarray,
    settings: EvalSettings | None = None,
    *,
    name: str = "prediction",
    **options,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Steps 1-4 of the protocol: ``(pred at GT size, scaled and clamped; valid mask; ratio)``.

    ``settings`` (or the ``EvalSettings`` fields as keywords: ``min_depth``, ``cap``,
    ``crop``, ``median_scaling``, ``protocol``, ...); ``name`` names the prediction in errors.
    ``ratio`` is 1.0 unless each frame is median-scaled (``align`` ``median-frame``, the
    default). Raises DataError for a NaN or all-zero prediction; returns an all-False mask
    when the frame has no valid ground truth.
    ``protocol="official"``: the ratio over all GT pixels of the frame, the clamp [1e-3, 80].
    """
    s = as_settings(settings, options)
    pred = check_prediction(pred, name)
    gt = np.asarray(gt, dtype=np.float32)
    if gt.ndim != 2:
        raise DataError(f"{name}: ground truth must be H×W, got shape {gt.shape}")
    pred = resize_depth(pred, gt.shape[0], gt.shape[1])
    mask = valid_mask(gt, min_depth=s.min_depth, cap=s.cap, crop=s.crop)
    with np.errstate(invalid="ignore"):
        scale_mask = (gt > 0) & np.isfinite(gt) if s.official else mask
    ratio = 1.0
    if s.frame_median and mask.any():
        try:
            ratio = median_scale_ratio(pred, gt, scale_mask)
        except DataError as exc:
            raise DataError(f"{name}: {exc}") from None
    low, high = OFFICIAL_CLAMP if s.official else (s.min_depth, s.cap)
    scaled = np.clip(pred * np.float32(ratio), low, high).astype(np.float32)
    return scaled, mask, ratio


def frame_accuracy(
    pred: np.ndarray,
    gt: np.ndarray,
    settings: EvalSettings | None = None,
    *,
    name: str = "prediction",
    **options,
) -> dict[str, float] | None:
    """Eigen metrics of one frame, plus ``scale`` (the median ratio), ``pixels``, ``clamped``
    (the share of valid pixels at the clamp) and ``negative`` (the share below zero before it).

    ``pred`` is an H'×W' depth map in metres at any size, ``gt`` H×W metres with 0 (or any value
    outside ``(min_depth, cap)``) for missing depth. Returns None when no pixel is valid.
    ``settings``, ``name`` and the keyword options as in ``scale_prediction``.
    """
    s = as_settings(settings, options)
    scaled, mask, ratio = scale_prediction(pred, gt, s, name=name)
    if not mask.any():
        return None
    metrics = compute_errors(np.asarray(gt, dtype=np.float32)[mask], scaled[mask])
    metrics["scale"] = ratio
    metrics["pixels"] = int(mask.sum())
    low, high = OFFICIAL_CLAMP if s.official else (s.min_depth, s.cap)
    values = scaled[mask]  # the share of valid pixels the clamp holds: another unit (mm)?
    metrics["clamped"] = float(np.mean((values >= high) | (values <= low)))
    metrics["negative"] = 0.0  # the share scored as min_depth for being < 0: not metres?
    if np.any(np.asarray(pred) < 0):
        raw = resize_depth(check_prediction(pred, name), mask.shape[0], mask.shape[1])
        metrics["negative"] = float(np.mean(raw[mask] < 0))
    return metrics


def mean_metrics(
    frames: Iterable[Mapping[str, float]], keys: Iterable[str] = ACCURACY_KEYS
) -> dict[str, float | None]:
    """Average each key over frames with equal weight (None where no frame has it)."""
    frames = list(frames)
    out: dict[str, float | None] = {}
    for key in keys:
        values = [float(f[key]) for f in frames if f.get(key) is not None]
        values = [v for v in values if np.isfinite(v)]
        out[key] = float(np.mean(values)) if values else None
    return out
