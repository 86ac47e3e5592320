"""Optical-flow-based warping error (OPW), as NVDS reports temporal consistency.

Wang et al., "Neural Video Depth Stabilizer" (ICCV 2023), Sec. 5: OPW compares each frame's
depth with the previous frame's depth warped by optical flow, inside a validity mask, after
normalising the maps so that methods of any scale compare:

    n(D) = (x − min x) / (max x − min x),  x = 1/D (disparity), per frame
    OPW_t = Σ_p M(p) · |n(D^t)(p) − W(n(D^{t−1}); O)(p)| / Σ_p M(p)
    OPW = mean over frames t ≥ 1

with O the backward flow of frame t (into t−1), W the bilinear backward warp. This is the
project's reading of the paper (``opw_protocol="flowgru"``); NVDS's released computation,
which masks nothing and weights by colour agreement, is ``nvds_*`` below. Here M is the
pixels whose flow target lies inside frame t−1 and that pass TDT's photometric confidence
(exp(−0.5 ‖I^t − Ī^t‖₁) > 0.05, RGB in [0, 255]), which needs only the one backward flow
every temporal metric here uses.
OPW is scale- and shift-free (per-frame normalisation), so alignment does not change it.
Lower is better.
"""

from __future__ import annotations

import numpy as np
import torch

from flowgru.errors import DataError
from flowgru.evaluate.temporal import TDT_EPS, TDT_THRESHOLD, _as_nchw, confidence_mask
from flowgru.ops.warp import backward_warp, resize_flow, resize_image


def normalise_disparity(depth: np.ndarray | torch.Tensor) -> torch.Tensor:
    """Min-max normalised disparity 1/D of a depth map (values ≤ 0 count as the far end)."""
    d = torch.as_tensor(np.asarray(depth), dtype=torch.float64)
    disp = torch.where(d > 0, 1.0 / d.clamp_min(1e-12), torch.zeros_like(d))
    lo, hi = disp.min(), disp.max()
    if not hi > lo:
        return torch.zeros_like(disp)
    return (disp - lo) / (hi - lo)


def frame_opw(
    depth,
    prev_depth,
    image,
    prev_image,
    flow,
    *,
    eps: float = TDT_EPS,
    th: float = TDT_THRESHOLD,
) -> float | None:
    """OPW of frame t (None when no pixel is valid); maps resized to the frames' size."""
    i_t = _as_nchw(image, channels_last=True)
    i_prev = _as_nchw(prev_image, channels_last=True)
    height, width = i_t.shape[-2:]
    f = resize_flow(_as_nchw(flow, channels_last=True), height, width)
    d_t = resize_image(_as_nchw(np.asarray(depth), channels_last=False), height, width)
    d_prev = resize_image(_as_nchw(np.asarray(prev_depth), channels_last=False), height, width)
    n_t = normalise_disparity(d_t[0, 0])
    n_prev = normalise_disparity(d_prev[0, 0])[None, None]
    warped = backward_warp(torch.cat((n_prev, i_prev), dim=1), f)
    conf = confidence_mask(i_t, warped[:, 1:], protocol="paper", eps=eps, th=th)[0]
    xs = torch.arange(width, dtype=torch.float64)[None, :] + f[0, 0]
    ys = torch.arange(height, dtype=torch.float64)[:, None] + f[0, 1]
    inside = (xs >= 0) & (xs <= width - 1) & (ys >= 0) & (ys <= height - 1)
    mask = conf & inside
    if not bool(mask.any()):
        return None
    err = (n_t - warped[0, 0]).abs()
    return float(err[mask].mean())


# --------------------------------------------------------------------------- the NVDS protocol
#
# ``opw_protocol="nvds"``: NVDS's released OPW computation, reproduced from its documented
# behaviour (docs/evaluation.md, "OPW protocols"): the raw prediction as disparity, warped
# bilinearly with zero padding (taps outside the image read 0, no occlusion mask); each map
# normalised by its lower median and mean absolute deviation (floor 1e-6) over all H×W pixels;
# the weight Σ_c exp(−50 (Î − I)²) with RGB in [0, 255] (a sum over channels, in [0, 3]);
# pair_t = 10 · mean over all pixels of weight · |Δ|; OPW = Σ_t pair_t / N (N frames).

NVDS_ALPHA = 50.0
NVDS_SCALE = 10.0
NVDS_MAD_FLOOR = 1e-6


def nvds_warp(values: np.ndarray, flow: np.ndarray) -> np.ndarray:
    """``values`` (H×W or H×W×C) sampled at (x + u, y + v), ``flow`` H×W×2 in pixels: bilinear,
    integer coordinates = pixel centres, taps outside the image read 0 (``grid_sample`` with
    ``align_corners=True``, ``padding_mode="zeros"``)."""
    v = np.asarray(values, dtype=np.float64)
    planar = v.ndim == 2
    x = torch.as_tensor(v[..., None] if planar else v).permute(2, 0, 1)[None]
    f = torch.as_tensor(np.asarray(flow, dtype=np.float64))
    h, w = f.shape[:2]
    if h < 2 or w < 2:
        raise DataError(f"OPW needs frames of at least 2x2 pixels, got {w}x{h}")
    gx = torch.arange(w, dtype=torch.float64)[None, :] + f[..., 0]
    gy = torch.arange(h, dtype=torch.float64)[:, None] + f[..., 1]
    grid = torch.stack([2.0 * gx / (w - 1) - 1.0, 2.0 * gy / (h - 1) - 1.0], dim=-1)[None]
    out = torch.nn.functional.grid_sample(
        x, grid, mode="bilinear", padding_mode="zeros", align_corners=True
    )[0].permute(1, 2, 0)
    out = out.numpy()
    return out[..., 0] if planar else out


def nvds_normalise(values: np.ndarray) -> np.ndarray:
    """``(x − median) / max(mean |x − median|, 1e-6)`` over all pixels, the median the lower
    one (sorted element (n − 1) // 2, as ``torch.median``)."""
    x = np.asarray(values, dtype=np.float64)
    flat = np.sort(x.ravel())
    centred = x - flat[(flat.size - 1) // 2]
    return centred / max(float(np.mean(np.abs(centred))), NVDS_MAD_FLOOR)


def nvds_weight(image: np.ndarray, warped: np.ndarray) -> np.ndarray:
    """``Σ_c exp(−50 (Î_c − I_c)²)``, H×W×C images in [0, 255]."""
    d = np.asarray(warped, dtype=np.float64) - np.asarray(image, dtype=np.float64)
    return np.exp(-NVDS_ALPHA * d * d).sum(axis=-1)


def nvds_pair_opw(disparity, prev_disparity, image, prev_image, flow) -> float:
    """``pair_t`` of frame t: 10 · mean over all pixels of weight · |n(Ŵ D_{t−1}) − n(D_t)|,
    with ``flow`` the backward flow of frame t (into t − 1), all at one size H×W."""
    prev = np.concatenate(
        [np.asarray(prev_disparity, np.float64)[..., None], np.asarray(prev_image, np.float64)],
        axis=-1,
    )
    warped = nvds_warp(prev, flow)  # one pass: the channels are sampled independently
    warped_disp, warped_rgb = warped[..., 0], warped[..., 1:]
    weight = nvds_weight(image, warped_rgb)
    diff = np.abs(nvds_normalise(warped_disp) - nvds_normalise(disparity))
    return float(NVDS_SCALE * np.mean(weight * diff))


def nvds_video_opw(pair_values, frames: int) -> float | None:
    """``Σ pair_t / N`` with N the number of frames (not N − 1 pairs); None without a pair."""
    values = list(pair_values)
    if not values or frames <= 0:
        return None
    return float(sum(values) / frames)
