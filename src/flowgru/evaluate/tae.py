"""Temporal alignment error (TAE) with camera poses, as Video Depth Anything defines it.

Chen et al., "Video Depth Anything: Consistent Depth Estimation for Super-Long Videos"
(CVPR 2025), eq. for TAE: for consecutive aligned depth maps D^k, D^{k+1} with camera poses,

    TAE = 1 / (2 (N − 1)) · Σ_{k=1}^{N−1} [ AbsRel(f(D^k, p^k), D^{k+1})
                                           + AbsRel(f(D^{k+1}, p^{k+1}_−), D^k) ]

where f reprojects a depth map into the other frame with the relative pose p (p_− its
inverse) and the intrinsics K. Here, for a source map D_s and target D_d:

- every valid source pixel (col, row) with depth z is lifted to X = z · K⁻¹ [col + 1, row + 1, 1]
  (the pixel convention of KITTI's P_rect and of the synthetic drives: centre at (col+1, row+1)),
  moved to the target camera, X' = T_d⁻¹ · T_s · X (T camera-to-world), and projected,
  (u', v') = K X' / z'; it lands on pixel (round(u') − 1, round(v') − 1);
- points behind the camera or outside the image are dropped; where several land on one pixel
  the nearest (smallest z') wins (a z-buffer);
- AbsRel = mean over landed pixels that are valid in the target of |z' − D_d| / D_d.

The per-pair value stored for frame k+1 is the mean of both directions, so the mean over
frames is the formula above. Valid pixels: where the frame has ground truth, its valid
pixels (min_depth < gt < cap, no crop); else every pixel. The depth maps are the aligned
predictions (the report names the alignment; Video Depth Anything uses scale-shift-video).
Lower is better; 0 for depth that is exactly consistent with the camera motion.
"""

from __future__ import annotations

import numpy as np


def reproject_depth(
    depth: np.ndarray, K: np.ndarray, T_dst_src: np.ndarray, mask: np.ndarray | None = None
) -> np.ndarray:
    """Depth of ``depth``'s points seen from the target camera, on the target's pixel grid
    (H×W, NaN where no point lands); ``T_dst_src`` maps source camera to target camera."""
    depth = np.asarray(depth, dtype=np.float64)
    h, w = depth.shape
    rows, cols = np.mgrid[0:h, 0:w]
    keep = depth > 0
    if mask is not None:
        keep &= mask
    z = depth[keep]
    pix = np.stack([cols[keep] + 1.0, rows[keep] + 1.0, np.ones_like(z)])
    points = (np.linalg.inv(K) @ pix) * z
    moved = T_dst_src[:3, :3] @ points + T_dst_src[:3, 3:4]
    zd = moved[2]
    front = zd > 1e-9
    proj = K @ moved[:, front]
    u = np.round(proj[0] / proj[2]).astype(np.int64) - 1
    v = np.round(proj[1] / proj[2]).astype(np.int64) - 1
    zd = zd[front]
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    out = np.full(h * w, np.inf)
    np.minimum.at(out, v[inside] * w + u[inside], zd[inside])
    out[np.isinf(out)] = np.nan
    return out.reshape(h, w)


def reprojection_absrel(
    src: np.ndarray,
    dst: np.ndarray,
    K: np.ndarray,
    T_dst_src: np.ndarray,
    src_mask: np.ndarray | None = None,
    dst_mask: np.ndarray | None = None,
) -> float | None:
    """AbsRel between ``src`` reprojected into the target camera and ``dst`` (None when no
    point lands on a valid target pixel)."""
    projected = reproject_depth(src, K, T_dst_src, src_mask)
    dst = np.asarray(dst, dtype=np.float64)
    ok = np.isfinite(projected) & (dst > 0)
    if dst_mask is not None:
        ok &= dst_mask
    if not ok.any():
        return None
    return float(np.mean(np.abs(projected[ok] - dst[ok]) / dst[ok]))


def frame_tae(
    depth: np.ndarray,
    prev_depth: np.ndarray,
    K: np.ndarray,
    pose: np.ndarray,
    prev_pose: np.ndarray,
    mask: np.ndarray | None = None,
    prev_mask: np.ndarray | None = None,
) -> float | None:
    """TAE of the pair (t−1, t): the mean of both reprojection directions; poses 4×4
    camera-to-world. None when neither direction has a landed valid pixel."""
    forward = np.linalg.inv(pose) @ prev_pose  # camera t-1 -> camera t
    a = reprojection_absrel(prev_depth, depth, K, forward, prev_mask, mask)
    b = reprojection_absrel(depth, prev_depth, K, np.linalg.inv(forward), mask, prev_mask)
    values = [v for v in (a, b) if v is not None]
    return float(np.mean(values)) if values else None
