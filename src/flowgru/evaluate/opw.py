"""Optical-flow-based warping error (OPW), as NVDS reports temporal consistency.

Wang et al., "Neural Video Depth Stabilizer" (ICCV 2023), Sec. 5: OPW compares each frame's
depth with the previous frame's depth warped by optical flow, inside a validity mask, after
normalising the maps so that methods of any scale compare:

    n(D) = (x − min x) / (max x − min x),  x = 1/D (disparity), per frame
    OPW_t = Σ_p M(p) · |n(D^t)(p) − W(n(D^{t−1}); O)(p)| / Σ_p M(p)
    OPW = mean over frames t ≥ 1

with O the backward flow of frame t (into t−1), W the bilinear backward warp. NVDS masks
occlusions with a forward-backward flow check; here M is the pixels whose flow target lies
inside frame t−1 and that pass TDT's photometric confidence (exp(−0.5 ‖I^t − Ī^t‖₁) > 0.05,
RGB in [0, 255]), which needs only the one backward flow every temporal metric here uses.
OPW is scale- and shift-free (per-frame normalisation), so alignment does not change it.
Lower is better.
"""

from __future__ import annotations

import numpy as np
import torch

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
