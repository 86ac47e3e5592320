"""Temporal consistency: temporal differences along trajectories (TDT, the paper's eqs. 14-15).

For a frame t with a prediction at t-1 and the backward flow O of frame t (a field on frame t
pointing into frame t-1, in pixels):

    D̄^t = W(D^{t-1}; O),  Ī^t = W(I^{t-1}; O)        (bilinear, border-clamped warp)
    C^t(p) = [exp(-eps · d(I^t(p), Ī^t(p))) > th]      eps = 0.5, th = 0.05, RGB in [0, 255]
    E(p) = C^t(p) · |D^t(p) - D̄^t(p)|

``protocol="paper"``: d is the L1 norm over the RGB channels (a sum) and TDT = ΣE / N with N the
number of pixels (eq. 14; C is eq. 15); maps at another size than the frames are resized to the
frames' size (bilinear; flow vectors rescaled). ``protocol="official"`` follows the authors'
script: d is the channel mean, TDT = ΣE / ΣC, and the depth maps, both frames and the flow are
resized to 1242×376 with ``cv2.INTER_AREA`` first, the flow vectors *not* rescaled (as the
script does).
In both, TDT<k is the fraction of *all* pixels with E < k (k = 1, 2, 3; non-confident pixels
have E = 0 and so count as below k).

The depth each protocol compares (``scoring.tdt_depth``): paper, the prediction median-scaled
and clamped as for accuracy; official, ``D · median(GT valid, whole frame) / median(D, all
pixels)`` without a clamp (``official_tdt_ratio``).

Lower TDT is better; higher TDT<k is better (the paper's Table III).
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

from flowgru.choices import PROTOCOLS
from flowgru.errors import DataError
from flowgru.ops.warp import backward_warp, resize_flow, resize_image

TDT_KEYS = ("tdt", "tdt_lt1", "tdt_lt2", "tdt_lt3")
TDT_EPS = 0.5
TDT_THRESHOLD = 0.05
TDT_THRESHOLDS = (1.0, 2.0, 3.0)
OFFICIAL_SIZE = (376, 1242)  # (height, width) the authors' TDT script works at


def _check_protocol(protocol: str) -> None:
    if protocol not in PROTOCOLS:
        raise DataError(f"unknown TDT protocol {protocol!r}; expected one of {PROTOCOLS}")


def _as_nchw(x: np.ndarray | torch.Tensor, channels_last: bool) -> torch.Tensor:
    """H×W, H×W×C (channels_last) or C×H×W array → 1×C×H×W float64 tensor."""
    t = torch.as_tensor(np.asarray(x) if not isinstance(x, torch.Tensor) else x)
    t = t.to(torch.float64)
    if t.dim() == 2:
        return t[None, None]
    if t.dim() == 3:
        return (t.permute(2, 0, 1) if channels_last else t)[None]
    if t.dim() == 4:
        return t
    raise DataError(f"expected a 2-D or 3-D map, got shape {tuple(t.shape)}")


def photometric_distance(
    image: torch.Tensor, warped: torch.Tensor, protocol: str = "paper"
) -> torch.Tensor:
    """N×H×W distance between two N×C×H×W images: channel sum (paper) or mean (official)."""
    _check_protocol(protocol)
    diff = (image - warped).abs()
    return diff.sum(dim=1) if protocol == "paper" else diff.mean(dim=1)


def confidence_mask(
    image: torch.Tensor,
    warped: torch.Tensor,
    *,
    protocol: str = "paper",
    eps: float = TDT_EPS,
    th: float = TDT_THRESHOLD,
) -> torch.Tensor:
    """Boolean N×H×W mask ``exp(-eps · d(I, Ī)) > th`` for N×C×H×W images in [0, 255].

    With the defaults a pixel is confident when d < ln(20) / 0.5 ≈ 5.99 grey levels.
    """
    return torch.exp(-eps * photometric_distance(image, warped, protocol)) > th  # eq. 15


def official_tdt_ratio(pred: np.ndarray, gt: np.ndarray) -> float | None:
    """The authors' TDT scale: median(GT over its valid pixels of the whole frame, no crop,
    no cap) / median(prediction over all its pixels); None without a valid GT pixel."""
    gt = np.asarray(gt, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        valid = gt[(gt > 0) & np.isfinite(gt)]
    med_pred = float(np.median(np.asarray(pred, dtype=np.float64)))
    if valid.size == 0 or not med_pred > 0:
        return None
    return float(np.median(valid)) / med_pred


def _area_resize(x: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """cv2.INTER_AREA resize of a 1×C×H×W float64 tensor (values, flow vectors unscaled)."""
    if tuple(x.shape[-2:]) == (height, width):
        return x
    hwc = np.ascontiguousarray(x[0].permute(1, 2, 0).numpy())
    out = cv2.resize(hwc, (width, height), interpolation=cv2.INTER_AREA)
    out = out.reshape(height, width, -1)
    return torch.from_numpy(out).permute(2, 0, 1)[None]


def _prepare(depth, prev_depth, image, prev_image, flow, protocol):
    d_t = _as_nchw(depth, channels_last=False)
    d_prev = _as_nchw(prev_depth, channels_last=False)
    i_t = _as_nchw(image, channels_last=True)
    i_prev = _as_nchw(prev_image, channels_last=True)
    f = _as_nchw(flow, channels_last=True)
    if f.shape[1] != 2:
        raise DataError(f"flow must be H×W×2, got shape {tuple(np.shape(flow))}")
    if i_t.shape != i_prev.shape:
        raise DataError(f"images differ in shape: {tuple(i_t.shape)} vs {tuple(i_prev.shape)}")
    if protocol == "official":
        height, width = OFFICIAL_SIZE
        return tuple(_area_resize(x, height, width) for x in (d_t, d_prev, i_t, i_prev, f))
    height, width = i_t.shape[-2:]
    d_t = resize_image(d_t, height, width)
    d_prev = resize_image(d_prev, height, width)
    i_t = resize_image(i_t, height, width)
    i_prev = resize_image(i_prev, height, width)
    f = resize_flow(f, height, width)
    return d_t, d_prev, i_t, i_prev, f


def tdt_error_map(
    depth,
    prev_depth,
    image,
    prev_image,
    flow,
    *,
    protocol: str = "paper",
    eps: float = TDT_EPS,
    th: float = TDT_THRESHOLD,
) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(E, C)``: the H×W maps C·|D^t - D̄^t| and the confidence C (bool).

    Everything runs in float64, so that an exactly consistent pair scores 0 to ~1e-12.

    ``depth``/``prev_depth``: H×W depth at t and t-1 (any size; resized bilinearly to the image
    size, or to 1242×376 for the official protocol); ``image``/``prev_image``: H×W×3 RGB in
    [0, 255] (uint8 or float); ``flow``: H×W×2 backward flow of frame t in pixels (resized with
    its vectors rescaled if its size differs).
    """
    _check_protocol(protocol)
    d_t, d_prev, i_t, i_prev, f = _prepare(depth, prev_depth, image, prev_image, flow, protocol)
    # one warp for depth and image together
    warped = backward_warp(torch.cat((d_prev, i_prev), dim=1), f)
    conf = confidence_mask(i_t, warped[:, 1:], protocol=protocol, eps=eps, th=th)[0]
    diff = (d_t[0, 0] - warped[0, 0]).abs().numpy()
    conf_np = conf.numpy()
    return np.where(conf_np, diff, 0.0), conf_np


def tdt_from_error_map(
    err: np.ndarray, conf: np.ndarray, *, protocol: str = "paper"
) -> dict[str, float]:
    """TDT and TDT<k of one frame from its error map ``E = C·|D - D̄|`` and confidence ``C``.

    paper: ``TDT = ΣE / N``; official: ``TDT = ΣE / ΣC`` (NaN when no pixel is confident).
    ``TDT<k = #(E < k) / N`` in both.
    """
    _check_protocol(protocol)
    err = np.asarray(err, dtype=np.float64)
    total = float(err.sum())
    if protocol == "paper":
        tdt = total / err.size  # eq. 14
    else:
        n_conf = int(np.count_nonzero(conf))
        tdt = total / n_conf if n_conf else float("nan")
    out = {"tdt": tdt}
    for k, key in zip(TDT_THRESHOLDS, TDT_KEYS[1:], strict=True):
        out[key] = float(np.count_nonzero(err < k)) / err.size
    out["confident"] = float(np.count_nonzero(conf)) / err.size
    return out


def frame_tdt(
    depth,
    prev_depth,
    image,
    prev_image,
    flow,
    *,
    protocol: str = "paper",
    eps: float = TDT_EPS,
    th: float = TDT_THRESHOLD,
) -> dict[str, float]:
    """TDT, TDT<1, TDT<2, TDT<3 (and the confident fraction) of frame t; see ``tdt_error_map``."""
    err, conf = tdt_error_map(
        depth, prev_depth, image, prev_image, flow, protocol=protocol, eps=eps, th=th
    )
    return tdt_from_error_map(err, conf, protocol=protocol)
