"""Helpers of the reliability tests: small inputs and snapshots of folders."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np


def write_frames(folder: Path, count: int = 3, size: tuple[int, int] = (32, 48), seed: int = 0):
    """``count`` random RGB PNG frames ``0.png, 1.png, ...`` of H×W ``size`` in ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    for i in range(count):
        cv2.imwrite(str(folder / f"{i}.png"), rng.integers(0, 255, (*size, 3), dtype=np.uint8))
    return folder


def snapshot(folder: Path) -> dict:
    """Every file under ``folder`` and its bytes: compare before and after to see writes."""
    if not folder.exists():
        return {}
    return {p.relative_to(folder): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


CALIB_CAM = """calib_time: 09-Jan-2012 13:57:47
R_rect_00: 1 0 0 0 1 0 0 0 1
P_rect_02: 50 0 24 2 0 50 16 0 0 0 1 0
P_rect_03: 50 0 24 -2 0 50 16 0 0 0 1 0
"""
CALIB_VELO = """calib_time: 15-Mar-2012 11:37:16
R: 0 -1 0 0 0 -1 1 0 0
T: 0 0 0
"""
DATE = "2011_09_26"
DRIVE = "2011_09_26_drive_0001_sync"
SEQ = f"{DATE}/{DRIVE}/image_02"


def kitti_root(
    root: Path, frames: int = 4, size: tuple[int, int] = (32, 48), velodyne: bool = True
) -> Path:
    """A tiny KITTI raw root: one camera of one drive, textured frames moving 1 px per frame,
    calibration and (``velodyne``) sweeps of points 5-20 m in front of the camera."""
    h, w = size
    rng = np.random.default_rng(0)
    texture = cv2.GaussianBlur(rng.integers(0, 256, (h, w + frames, 3), dtype=np.uint8), (0, 0), 1)
    drive = root / DATE / DRIVE
    (drive / "image_02" / "data").mkdir(parents=True)
    (root / DATE / "calib_cam_to_cam.txt").write_text(CALIB_CAM)
    (root / DATE / "calib_velo_to_cam.txt").write_text(CALIB_VELO)
    for f in range(frames):
        cv2.imwrite(str(drive / "image_02" / "data" / f"{f:010d}.png"), texture[:, f : f + w])
        if velodyne:
            n = 400
            pts = np.stack(
                [
                    rng.uniform(5, 20, n),  # forward
                    rng.uniform(-3, 3, n),  # left
                    rng.uniform(-1, 1, n),  # up
                    np.ones(n),
                ],
                axis=1,
            ).astype("<f4")
            velo = drive / "velodyne_points" / "data" / f"{f:010d}.bin"
            velo.parent.mkdir(parents=True, exist_ok=True)
            velo.write_bytes(pts.tobytes())
    return root


def write_predictions(pred: Path, frames: int = 4, size: tuple[int, int] = (32, 48)) -> Path:
    """Depth PNGs (10 m everywhere, a gradient across) for the frames of ``kitti_root``."""
    from flowgru.io.depth_png import write_depth_png

    h, w = size
    for f in range(frames):
        depth = 10 + np.tile(np.linspace(0, 1, w), (h, 1))
        write_depth_png(pred / SEQ / f"{f:010d}.png", depth)
    return pred
