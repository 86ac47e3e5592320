"""Pieces the benchmark readers share: per-frame depth files, per-frame poses, matrices."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from flowgru.errors import DataError
from flowgru.io.png_check import read_png_unchanged


def read_depth_png(path: Path, scale: float) -> np.ndarray:
    """A uint16 depth PNG as float32 metres (value / ``scale``; 0 = no depth)."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: depth map not found")
    array = read_png_unchanged(path, "PNG")
    if array.ndim != 2 or array.dtype != np.uint16:
        raise DataError(
            f"{path}: expected a single-channel uint16 depth PNG, got {array.dtype} with shape "
            f"{array.shape}"
        )
    return array.astype(np.float32) / np.float32(scale)


def read_matrix(path: Path, rows: int, cols: int, what: str = "matrix") -> np.ndarray:
    """A whitespace-separated ``rows``×``cols`` text matrix (DataError naming the file)."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: {what} not found")
    try:
        values = np.array(path.read_text().split(), dtype=np.float64)
    except (OSError, ValueError) as exc:
        raise DataError(f"{path}: unreadable {what} ({exc})") from None
    if values.size != rows * cols:
        raise DataError(f"{path}: expected {rows}x{cols} numbers for the {what}, got {values.size}")
    matrix = values.reshape(rows, cols)
    if not np.all(np.isfinite(matrix)):
        raise DataError(f"{path}: the {what} holds non-finite values (an invalid pose?)")
    return matrix


def intrinsics(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def check_depth_size(depth: np.ndarray, path: Path, size: tuple[int, int]) -> np.ndarray:
    if depth.shape != tuple(size):
        raise DataError(
            f"{path}: depth map is {depth.shape[1]}x{depth.shape[0]}, the sequence's first is "
            f"{size[1]}x{size[0]}"
        )
    return depth


@dataclass(frozen=True)
class FileDepth:
    """Ground truth from one file per frame, read by ``reader(path)`` into metres (at the
    files' own size: the frames' size is ignored); every map of a sequence has one size."""

    paths: dict[int, Path] = field(repr=False)
    reader: Callable[[Path], np.ndarray] = field(repr=False)
    size: tuple[int, int] = (0, 0)

    def has(self, frame: int) -> bool:
        return frame in self.paths

    def read(self, frame: int, height: int, width: int) -> np.ndarray | None:
        if frame not in self.paths:
            return None
        depth = self.reader(self.paths[frame])
        if not np.all(np.isfinite(depth)):
            raise DataError(f"{self.paths[frame]}: depth map holds NaN or infinite values")
        return check_depth_size(depth, self.paths[frame], self.size)


@dataclass(frozen=True)
class FrameCamera:
    """K (of the depth maps, whose size is ``size``) and a pose per frame, read on demand by
    ``pose(frame)`` (4×4 camera-to-world)."""

    K: np.ndarray = field(repr=False)
    size: tuple[int, int]
    frames: tuple[int, ...]
    pose: Callable[[int], np.ndarray] = field(repr=False)

    def geometry(self) -> tuple[np.ndarray, dict[int, np.ndarray]]:
        return self.K, {frame: self.pose(frame) for frame in self.frames}


@dataclass(frozen=True)
class PoseFiles:
    """Poses from one 4×4 camera-to-world text file per frame (ScanNet's ``pose/<i>.txt``)."""

    paths: dict[int, Path] = field(repr=False)

    def __call__(self, frame: int) -> np.ndarray:
        if frame not in self.paths:
            raise DataError(f"frame {frame}: no pose file")
        return read_matrix(self.paths[frame], 4, 4, "camera pose")


@dataclass(frozen=True)
class FixedPoses:
    """Poses known up front (TUM / Bonn ``groundtruth.txt``); a frame without one is an
    error naming ``source`` when TAE asks for it."""

    poses: dict[int, np.ndarray] = field(repr=False)
    source: str = ""
    missing: str = ""

    def __call__(self, frame: int) -> np.ndarray:
        if frame not in self.poses:
            raise DataError(
                f"{self.source}: no ground-truth pose for {self.missing or 'frame'} {frame}"
            )
        return self.poses[frame]


def pick(items: list, max_frames: int | None, stride: int = 1, start: int = 0) -> list:
    """``items[start::stride]`` limited to ``max_frames`` (a benchmark's clip)."""
    chosen = items[start::stride]
    return chosen if max_frames is None else chosen[:max_frames]
