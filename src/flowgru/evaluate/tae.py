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

from flowgru.errors import DataError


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


# --------------------------------------------------------------------------- the VDA protocol
#
# ``tae_protocol="vda"``: Video Depth Anything's released TAE evaluation, reproduced from its
# documented behaviour (docs/evaluation.md, "TAE protocols"). Differences from the project's
# definition above: one scale and shift per clip fitted in disparity on the cropped frames
# (``VdaClipFit``), GT rows 8:-8 and columns 11:-11 cut off with K *not* shifted for it, the
# integer pixel grid (x = 0..W-1, no centre offset), rounding half to even, no test z' > 0, no
# z-buffer (one write per pixel survives: the last in row-major source order), every pixel
# lifted (the ground truth's validity plays no role), the target's depth as the denominator,
# a pair direction with no valid pixel counting as 0, and the result × 100.

VDA_CROP = (8, 8, 11, 11)  # rows cut at the top and bottom, columns at the left and right
VDA_FLOOR = 1e-3  # prediction floor, aligned-disparity floor and depth floor
VDA_GT_EPS = 1e-8  # the fit's target is 1 / (gt + 1e-8)


def vda_crop(array: np.ndarray, crop: tuple[int, int, int, int] = VDA_CROP) -> np.ndarray:
    """``array[..., top:H-bottom, left:W-right]`` (the crop by pixel counts)."""
    top, bottom, left, right = crop
    h, w = array.shape[-2:]
    if h <= top + bottom or w <= left + right:
        raise DataError(
            f"a {w}x{h} map is too small for the crop {crop} (top, bottom, left, right)"
        )
    return array[..., top : h - bottom, left : w - right]


def vda_prediction(
    pred: np.ndarray, size: tuple[int, int], crop: tuple[int, int, int, int] = VDA_CROP
) -> np.ndarray:
    """The prediction as VDA's ``--hard_crop`` sees it: cropped by the same pixel counts at its
    own resolution, then, only if that differs from the cropped GT's ``size`` (H, W), resized
    with ``cv2.resize`` (bilinear, INTER_LINEAR). float64."""
    import cv2

    cropped = vda_crop(np.asarray(pred, dtype=np.float32), crop)
    if cropped.shape != tuple(size):
        cropped = cv2.resize(cropped, (size[1], size[0]), interpolation=cv2.INTER_LINEAR)
    return cropped.astype(np.float64)


def vda_valid(gt: np.ndarray, max_depth: float) -> np.ndarray:
    """GT pixels the fit uses: 1e-3 < gt < max_depth."""
    gt = np.asarray(gt, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        return (gt > VDA_FLOOR) & (gt < max_depth)


class VdaClipFit:
    """One ``(s, t)`` per clip: least squares of ``s·p + t = 1/(gt + 1e-8)`` over the valid GT
    pixels of every frame, ``p = max(pred, 1e-3)``; running float64 sums (the normal
    equations), so a clip is fitted in one pass with two frames in memory."""

    def __init__(self, max_depth: float) -> None:
        self.max_depth = float(max_depth)
        self.n = 0
        self.sp = self.sy = self.spp = self.spy = 0.0

    def add(self, pred: np.ndarray, gt: np.ndarray, mask: np.ndarray | None = None) -> None:
        """``pred`` (disparity, as ``vda_prediction`` returns it) and ``gt`` (metres), both
        cropped to one size (or ``mask`` says which pixels are inside the crop)."""
        mask = (
            vda_valid(gt, self.max_depth) if mask is None else mask & vda_valid(gt, self.max_depth)
        )
        p = np.maximum(np.asarray(pred, dtype=np.float64), VDA_FLOOR)[mask]
        y = 1.0 / (np.asarray(gt, dtype=np.float64)[mask] + VDA_GT_EPS)
        self.n += p.size
        self.sp += float(p.sum())
        self.sy += float(y.sum())
        self.spp += float(p @ p)
        self.spy += float(p @ y)

    def solve(self, where: str = "clip") -> tuple[float, float]:
        if self.n == 0:
            raise DataError(
                f"{where}: no valid ground-truth pixel (1e-3 < gt < "
                f"{self.max_depth:g}) inside the crop to fit the scale and shift on"
            )
        det = self.n * self.spp - self.sp * self.sp
        if not abs(det) > 1e-12 * max(self.n * self.spp, 1e-300):
            raise DataError(
                f"{where}: the prediction is constant over the valid pixels; no "
                "scale and shift can be fitted"
            )
        s = (self.n * self.spy - self.sp * self.sy) / det
        return float(s), float((self.sy - s * self.sp) / self.n)


def vda_fit(preds: np.ndarray, gts: np.ndarray, max_depth: float) -> tuple[float, float]:
    """The clip's ``(s, t)`` by ``np.linalg.lstsq`` on stacked arrays (the reference path;
    ``VdaClipFit`` gives the same to rounding)."""
    mask = vda_valid(gts, max_depth)
    p = np.maximum(np.asarray(preds, dtype=np.float64), VDA_FLOOR)[mask]
    y = 1.0 / (np.asarray(gts, dtype=np.float64)[mask] + VDA_GT_EPS)
    A = np.stack([p, np.ones_like(p)], axis=1)
    (s, t), *_ = np.linalg.lstsq(A, y, rcond=None)
    return float(s), float(t)


def vda_depth(pred: np.ndarray, s: float, t: float, max_depth: float) -> np.ndarray:
    """Aligned depth: ``clip(1 / max(s·max(pred, 1e-3) + t, 1e-3), 1e-3, max_depth)``."""
    p = np.maximum(np.asarray(pred, dtype=np.float64), VDA_FLOOR)
    aligned = np.maximum(s * p + t, VDA_FLOOR)
    return np.clip(1.0 / aligned, VDA_FLOOR, max_depth)


def vda_reproject(depth: np.ndarray, K: np.ndarray, T_dst_src: np.ndarray) -> np.ndarray:
    """``depth`` splatted into the target camera (H×W, 0 where nothing lands), VDA's way:
    integer pixel grid, K's fx, fy, cx, cy as given, rounding half to even, no z' > 0 test,
    no z-buffer (the last write in row-major source order survives)."""
    depth = np.asarray(depth, dtype=np.float64)
    h, w = depth.shape
    fx, fy, cx, cy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
    rows, cols = np.mgrid[0:h, 0:w].astype(np.float64)
    z = depth.ravel()
    points = np.stack([(cols.ravel() - cx) * z / fx, (rows.ravel() - cy) * z / fy, z])
    T = np.asarray(T_dst_src, dtype=np.float64)
    moved = T[:3, :3] @ points + T[:3, 3:4]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.round(moved[0] * fx / moved[2] + cx)  # np.round: half to even, as torch.round
        v = np.round(moved[1] * fy / moved[2] + cy)
        inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)  # False for NaN
    index = v[inside].astype(np.int64) * w + u[inside].astype(np.int64)
    values = moved[2][inside]
    # the last write in source order: per target pixel, the largest source position
    last = np.full(h * w, -1, dtype=np.int64)
    np.maximum.at(last, index, np.arange(index.size))
    out = np.zeros(h * w)
    hit = last >= 0
    out[hit] = values[last[hit]]
    return out.reshape(h, w)


def vda_direction_error(
    src: np.ndarray, dst: np.ndarray, K: np.ndarray, T_dst_src: np.ndarray, dst_mask=None
) -> float:
    """AbsRel ``|D_dst − D_proj| / D_dst`` over pixels with ``D_proj > 0``, ``D_dst > 0`` (and
    ``dst_mask``); 0.0 when no pixel is valid."""
    projected = vda_reproject(src, K, T_dst_src)
    dst = np.asarray(dst, dtype=np.float64)
    ok = (projected > 0) & (dst > 0)
    if dst_mask is not None:
        ok &= dst_mask
    if not ok.any():
        return 0.0
    return float(np.mean(np.abs(dst[ok] - projected[ok]) / dst[ok]))


def vda_pair(
    depth: np.ndarray, next_depth: np.ndarray, K: np.ndarray, pose: np.ndarray, next_pose
) -> tuple[float, float]:
    """``(e_{i→i+1}, e_{i+1→i})`` of the pair (i, i+1); poses camera-to-world; K of frame i
    serves both directions."""
    T = np.linalg.inv(np.asarray(next_pose, np.float64)) @ np.asarray(pose, np.float64)
    forward = vda_direction_error(depth, next_depth, K, T)
    backward = vda_direction_error(next_depth, depth, K, np.linalg.inv(T))
    return forward, backward


def vda_clip_tae(pair_errors: list[tuple[float, float]]) -> float | None:
    """``100 · Σ (e_f + e_b) / (2 (N − 1))`` over the N − 1 pairs of N frames (None for N < 2)."""
    if not pair_errors:
        return None
    total = sum(f + b for f, b in pair_errors)
    return 100.0 * total / (2 * len(pair_errors))


def vda_tae(
    preds: np.ndarray,
    gts: np.ndarray,
    Ks,
    poses,
    *,
    max_depth: float = 10.0,
    crop: tuple[int, int, int, int] = VDA_CROP,
) -> float | None:
    """TAE of one clip by VDA's protocol, on arrays: ``preds`` N×h×w disparity (any size),
    ``gts`` N×H×W metres (uncropped), ``Ks`` one 3×3 (or 4×4) or one per frame, ``poses``
    N camera-to-world 4×4."""
    gts = vda_crop(np.asarray(gts, dtype=np.float64), crop)
    size = gts.shape[1:]
    p = np.stack([vda_prediction(x, size, crop) for x in preds])
    s, t = vda_fit(p, gts, max_depth)
    depth = vda_depth(p, s, t, max_depth)
    Ks = [Ks] * len(depth) if np.ndim(Ks) == 2 else list(Ks)
    pairs = [
        vda_pair(depth[i], depth[i + 1], Ks[i], poses[i], poses[i + 1])
        for i in range(len(depth) - 1)
    ]
    return vda_clip_tae(pairs)
