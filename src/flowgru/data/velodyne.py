"""Velodyne sweeps (``.bin``: float32 x, y, z, reflectance per point) and their projection to a
sparse depth map by the Eigen-split convention (docs/contracts.md, "Files"):

* keep points with forward coordinate x ≥ 0 (Velodyne frame),
* project with P_rect_0X · R_rect_00 · [R|T]velo→cam,
* pixel (round(u) − 1, round(v) − 1) with (u, v) = (x/z, y/z) of the projection (the "− 1" is
  the MATLAB-to-0-based shift of the original Eigen code), in-bounds pixels only,
* depth = projected z, and where several points land on one pixel the nearest one wins.

``np.round`` rounds halves to even, like the reference Python ports of that convention.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from flowgru.data.calib import KittiCalib
from flowgru.errors import DataError
from flowgru.io.reading import read_input_bytes

# a KITTI sweep (HDL-64E) holds ~120,000 points, 1.9 MB; past this a file is no sweep, and
# projecting it would take ~10x its size in memory
MAX_SWEEP_POINTS = 4_000_000


def read_velodyne(path: str | os.PathLike) -> np.ndarray:
    """Read a sweep as an N×4 float32 array (x, y, z, reflectance); a file of more than
    :data:`MAX_SWEEP_POINTS` points is refused before it is read."""
    path = Path(path)
    try:
        size = path.stat().st_size
    except OSError:
        size = 0  # named by the read below
    if size > 16 * MAX_SWEEP_POINTS:
        raise DataError(
            f"{path}: Velodyne sweep of {size / 2**20:.0f} MiB ({size // 16:,} points), more "
            f"than any lidar sweep holds (at most {MAX_SWEEP_POINTS:,} points here; a KITTI "
            "sweep holds ~120,000): not a sweep"
        )
    data = read_input_bytes(path, "Velodyne sweep")
    if not data:
        raise DataError(f"{path}: Velodyne sweep is empty (0 bytes); the file is truncated")
    if len(data) % 16:
        raise DataError(
            f"{path}: Velodyne .bin size {len(data)} bytes is not a multiple of 16 "
            "(4 float32 per point); the file is truncated or not a sweep"
        )
    points = np.frombuffer(data, dtype="<f4").reshape(-1, 4).astype(np.float32)
    bad = ~np.isfinite(points[:, :3]).all(axis=1)
    if bad.any():
        raise DataError(
            f"{path}: {int(bad.sum())} of {len(points)} Velodyne points hold NaN or infinite "
            "coordinates; the file is corrupt"
        )
    return points


def project_velodyne(
    points: np.ndarray, calib: KittiCalib, camera: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel columns, rows (0-based ints, not yet bounds-checked) and depths of kept points."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] < 3:
        raise DataError(f"points must be N×3 or N×4, got {points.shape}")
    points = points[points[:, 0] >= 0]
    homo = np.concatenate([points[:, :3], np.ones((len(points), 1))], axis=1)
    proj = homo @ calib.velo_to_image(camera).T
    z = proj[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = proj[:, 0] / z
        v = proj[:, 1] / z
    finite = np.isfinite(u) & np.isfinite(v)
    col = np.full(len(z), -1, dtype=np.int64)
    row = np.full(len(z), -1, dtype=np.int64)
    col[finite] = np.round(u[finite]).astype(np.int64) - 1
    row[finite] = np.round(v[finite]).astype(np.int64) - 1
    return col, row, z


def velodyne_depth(
    points: np.ndarray, calib: KittiCalib, camera: int, height: int, width: int
) -> np.ndarray:
    """H×W float32 sparse depth in metres (0 = no point) from one sweep, nearest point wins."""
    col, row, z = project_velodyne(points, calib, camera)
    keep = (col >= 0) & (col < width) & (row >= 0) & (row < height) & (z > 0)
    col, row, z = col[keep], row[keep], z[keep]
    depth = np.full(height * width, np.inf)
    np.minimum.at(depth, row * width + col, z)
    depth[np.isinf(depth)] = 0.0
    return depth.reshape(height, width).astype(np.float32)
