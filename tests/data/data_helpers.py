"""Helpers shared by the data tests: the shared folder and tiny KITTI-layout roots."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

CALIB_CAM = """calib_time: 09-Jan-2012 13:57:47
R_rect_00: 1 0 0 0 1 0 0 0 1
P_rect_00: 50 0 32 0 0 50 16 0 0 0 1 0
P_rect_02: 50 0 32 2 0 50 16 0 0 0 1 0
P_rect_03: 50 0 32 -2 0 50 16 0 0 0 1 0
"""
CALIB_VELO = """calib_time: 15-Mar-2012 11:37:16
R: 0 -1 0 0 0 -1 1 0 0
T: 0 0 0
"""


def shared_dir() -> Path:
    env = os.environ.get("FLOWGRU_SHARED")
    return Path(env) if env else Path(__file__).resolve().parents[2] / ".." / "shared"


def pattern_image(frame: int, height: int, width: int) -> np.ndarray:
    """RGB uint8 whose pixels encode x (R), y (G) and the frame number (B)."""
    y, x = np.mgrid[0:height, 0:width]
    return np.stack([x % 256, y % 256, np.full_like(x, frame % 256)], axis=-1).astype(np.uint8)


def write_rgb(path: Path, rgb: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))


def make_kitti_root(
    root: Path,
    frames: int = 6,
    height: int = 32,
    width: int = 64,
    date: str = "2011_09_26",
    drive: str = "2011_09_26_drive_0001_sync",
    camera: str = "image_02",
    annotated: bool = False,
) -> Path:
    """A tiny KITTI raw root: pattern frames, calibration, optional annotation maps (depth =
    1 + frame + x / 100 metres)."""
    date_dir = root / date
    date_dir.mkdir(parents=True, exist_ok=True)
    (date_dir / "calib_cam_to_cam.txt").write_text(CALIB_CAM)
    (date_dir / "calib_velo_to_cam.txt").write_text(CALIB_VELO)
    for f in range(frames):
        write_rgb(
            date_dir / drive / camera / "data" / f"{f:010d}.png", pattern_image(f, height, width)
        )
        if annotated:
            depth = 1 + f + np.tile(np.arange(width) / 100.0, (height, 1))
            raw = np.round(depth * 256).astype(np.uint16)
            out = date_dir / drive / "proj_depth" / "groundtruth" / camera / f"{f:010d}.png"
            out.parent.mkdir(parents=True, exist_ok=True)
            assert cv2.imwrite(str(out), raw)
    return root
