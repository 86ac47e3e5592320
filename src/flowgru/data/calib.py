"""KITTI calibration files: ``calib_cam_to_cam.txt`` and ``calib_velo_to_cam.txt``.

Both are ``KEY: numbers`` text files. Lines whose value is not all (finite) numbers
(``calib_time: 09-Jan-2012 13:57:47``) are kept as text and never returned as matrices; asking
for such a key as numbers says it is unparseable (not missing).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from flowgru.errors import DataError


@dataclass(frozen=True)
class CalibFile:
    """The parsed contents of one calibration file; ``get`` raises a DataError naming it."""

    path: Path
    values: dict[str, np.ndarray]
    text: dict[str, str] = field(default_factory=dict)  # keys whose value is not all numbers

    def get(self, key: str, size: int | None = None) -> np.ndarray:
        """The numbers stored under ``key`` (float64), optionally checked to hold ``size``."""
        if key not in self.values and key in self.text:
            raise DataError(
                f"{self.path}: calibration key {key!r} is unparseable: {self.text[key][:60]!r} "
                "is not a list of numbers"
            )
        if key not in self.values:
            raise DataError(f"{self.path}: calibration key {key!r} is missing")
        value = self.values[key]
        if size is not None and value.size != size:
            raise DataError(
                f"{self.path}: calibration key {key!r} has {value.size} numbers, expected {size}"
            )
        return value

    def matrix(self, key: str, rows: int, cols: int) -> np.ndarray:
        return self.get(key, rows * cols).reshape(rows, cols)


def read_calib_file(path: str | os.PathLike) -> CalibFile:
    """Parse a ``KEY: n1 n2 ...`` file; missing file or a malformed line → DataError."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except FileNotFoundError:
        raise DataError(f"{path}: calibration file not found") from None
    except OSError as exc:
        raise DataError(f"{path}: calibration file unreadable ({exc})") from None
    values: dict[str, np.ndarray] = {}
    text_values: dict[str, str] = {}
    for number, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line:
            continue
        key, sep, rest = line.partition(":")
        if not sep:
            raise DataError(f"{path}: line {number} is not 'KEY: values': {line[:60]!r}")
        try:
            numbers = np.array([float(v) for v in rest.split()], dtype=np.float64)
        except ValueError:
            text_values[key.strip()] = rest.strip()  # a text entry such as calib_time
            continue
        if not np.isfinite(numbers).all():
            text_values[key.strip()] = rest.strip()  # nan / inf: not a usable number
            continue
        values[key.strip()] = numbers
    return CalibFile(path, values, text_values)


@dataclass(frozen=True)
class KittiCalib:
    """Camera and Velodyne calibration of one KITTI recording date."""

    cam_to_cam: CalibFile
    velo_to_cam: CalibFile

    def rect(self) -> np.ndarray:
        """4×4 homogeneous R_rect_00."""
        out = np.eye(4)
        out[:3, :3] = self.cam_to_cam.matrix("R_rect_00", 3, 3)
        return out

    def projection(self, camera: int) -> np.ndarray:
        """3×4 P_rect_0X of camera ``camera`` (0..3)."""
        return self.cam_to_cam.matrix(f"P_rect_0{camera}", 3, 4)

    def velo_to_camera(self) -> np.ndarray:
        """4×4 homogeneous [R|T] from Velodyne to the (unrectified) camera 0 frame."""
        out = np.eye(4)
        out[:3, :3] = self.velo_to_cam.matrix("R", 3, 3)
        out[:3, 3] = self.velo_to_cam.get("T", 3)
        return out

    def velo_to_image(self, camera: int) -> np.ndarray:
        """3×4 P_rect_0X · R_rect_00 · [R|T]velo→cam, the Eigen-split projection."""
        return self.projection(camera) @ self.rect() @ self.velo_to_camera()


def read_kitti_calib(date_dir: str | os.PathLike) -> KittiCalib:
    """Read ``DATE/calib_cam_to_cam.txt`` and ``DATE/calib_velo_to_cam.txt``."""
    date_dir = Path(date_dir)
    return KittiCalib(
        read_calib_file(date_dir / "calib_cam_to_cam.txt"),
        read_calib_file(date_dir / "calib_velo_to_cam.txt"),
    )
