"""KITTI raw roots: every camera (image_02, image_03) of every drive is a monocular sequence.

Layout (docs/contracts.md, "Files"): ``ROOT/DATE/calib_*.txt``,
``ROOT/DATE/DRIVE/image_0X/data/NNNNNNNNNN.png``,
``ROOT/DATE/DRIVE/velodyne_points/data/NNNNNNNNNN.bin``, and optionally the depth-annotation
maps ``ROOT/DATE/DRIVE/proj_depth/groundtruth/image_0X/NNNNNNNNNN.png``. The official depth
annotations can also live in their own tree, ``GT_ROOT/{train,val}/DRIVE/proj_depth/
groundtruth/image_0X/`` (``gt_root``). Synthetic drives use this layout with DATE
``2000_01_01`` and add ``DRIVE/flow_gt/image_0X/NNNNNNNNNN.flo``.

Ground truth is chosen per sequence (``gt="auto"``): the annotation maps where the sequence
has an annotation folder (frames without a map, such as the first and last five of a KITTI
drive, then have no ground truth: annotation and Velodyne depth are not mixed), else the
Velodyne sweeps projected by the Eigen convention (``flowgru.data.velodyne``).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from flowgru.data.calib import KittiCalib, read_kitti_calib
from flowgru.data.naming import check_no_unread_images, natural_sorted
from flowgru.data.sequence import NoDepth, Sequence, check_frames, read_rgb
from flowgru.data.velodyne import read_velodyne, velodyne_depth
from flowgru.errors import ConfigError, DataError
from flowgru.io.depth_png import read_depth_png

__all__ = ["Sequence", "list_kitti_sequences", "is_kitti_root", "read_rgb", "CAMERAS"]

CAMERAS = ("image_02", "image_03")
_FRAME = re.compile(r"^(\d+)\.png$")
_GT_MODES = ("auto", "annotated", "velodyne", "none")


@dataclass(frozen=True)
class AnnotatedDepth:
    """Depth-annotation maps (uint16 PNG, metres × 256) in one folder."""

    folder: Path
    name_format: str = "{frame:010d}"

    def path(self, frame: int) -> Path:
        return self.folder / f"{self.name_format.format(frame=frame)}.png"

    def has(self, frame: int) -> bool:
        return self.path(frame).is_file()

    def read(self, frame: int, height: int, width: int) -> np.ndarray | None:
        depth = read_depth_png(self.path(frame))
        if depth.shape != (height, width):
            raise DataError(
                f"{self.path(frame)}: depth map is {depth.shape[1]}x{depth.shape[0]}, "
                f"the frames are {width}x{height}"
            )
        return depth


@dataclass(frozen=True)
class VelodyneDepth:
    """Sparse depth from the Velodyne sweeps of a drive (Eigen convention)."""

    folder: Path
    date_dir: Path
    camera: int
    _calib: list[KittiCalib] = field(default_factory=list, repr=False, compare=False)

    def path(self, frame: int) -> Path:
        return self.folder / f"{frame:010d}.bin"

    def calib(self) -> KittiCalib:
        if not self._calib:
            self._calib.append(read_kitti_calib(self.date_dir))
        return self._calib[0]

    def has(self, frame: int) -> bool:
        return self.path(frame).is_file()

    def read(self, frame: int, height: int, width: int) -> np.ndarray | None:
        return velodyne_depth(
            read_velodyne(self.path(frame)), self.calib(), self.camera, height, width
        )


def _frame_files(folder: Path) -> dict[int, Path]:
    check_no_unread_images(folder, (".png",))  # KITTI's frames are PNG: a .jpg is refused
    files: dict[int, Path] = {}
    for path in folder.iterdir():
        match = _FRAME.match(path.name)
        if match:
            other = files.setdefault(int(match.group(1)), path)
            if other != path:  # 1.png beside 0000000001.png: which one wins is listing order
                first, second = sorted((other, path))
                raise DataError(
                    f"{second}: names the same frame as {first} (numbers equal but for zero "
                    "padding); keep one of them"
                )
    return files


def _annotation_dir(date_dir: Path, drive: str, camera: str, gt_root: Path | None) -> Path | None:
    local = date_dir / drive / "proj_depth" / "groundtruth" / camera
    if local.is_dir():
        return local
    if gt_root is not None:
        for split in ("train", "val"):
            candidate = gt_root / split / drive / "proj_depth" / "groundtruth" / camera
            if candidate.is_dir():
                return candidate
    return None


def is_kitti_root(root: Path) -> bool:
    """True when ``root`` holds at least one ``DATE/DRIVE/image_0X/data`` folder."""
    return any(
        (drive / cam / "data").is_dir()
        for date in _dirs(root)
        for drive in _dirs(date)
        for cam in CAMERAS
    )


def _dirs(folder: Path) -> list[Path]:
    try:
        return natural_sorted(
            p for p in folder.iterdir() if p.is_dir() and not p.name.startswith(".")
        )
    except OSError:
        return []


def list_kitti_sequences(
    root: str | os.PathLike,
    gt_root: str | os.PathLike | None = None,
    gt: str = "auto",
    check_sizes: bool = True,
) -> list[Sequence]:
    """All camera sequences under a KITTI raw root, sorted by key.

    ``gt``: ``auto`` (annotation maps where the sequence has them, else Velodyne),
    ``annotated``, ``velodyne`` or ``none``. Gaps in frame numbering and frames of different
    sizes raise a DataError naming the files (``check_sizes`` reads each PNG header).
    """
    if gt not in _GT_MODES:
        raise ConfigError(f"gt must be one of {_GT_MODES}, got {gt!r}")
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root}: data root not found")
    gt_path = Path(gt_root) if gt_root is not None else None
    sequences: list[Sequence] = []
    for date_dir in _dirs(root):
        for drive_dir in _dirs(date_dir):
            for camera in CAMERAS:
                data = drive_dir / camera / "data"
                if not data.is_dir():
                    continue
                files = _frame_files(data)
                if not files:
                    continue
                frames = sorted(files)
                size = check_frames(frames, files, check_sizes)
                depth = _depth_source(date_dir, drive_dir, camera, gt_path, gt)
                flow_gt = drive_dir / "flow_gt" / camera
                sequences.append(
                    Sequence(
                        key=f"{date_dir.name}/{drive_dir.name}/{camera}",
                        frames=frames,
                        images=files,
                        size=size,
                        rel_dir=Path(date_dir.name, drive_dir.name, camera),
                        name_format="{frame:010d}",
                        depth=depth,
                        flow_gt_dir=flow_gt if flow_gt.is_dir() else None,
                        kind="kitti",
                    )
                )
    return sequences


def _depth_source(date_dir: Path, drive_dir: Path, camera: str, gt_root: Path | None, gt: str):
    if gt == "none":
        return NoDepth()
    if gt in ("auto", "annotated"):
        folder = _annotation_dir(date_dir, drive_dir.name, camera, gt_root)
        if folder is not None:
            return AnnotatedDepth(folder)
        if gt == "annotated":
            return NoDepth()
    velo = drive_dir / "velodyne_points" / "data"
    if velo.is_dir():
        return VelodyneDepth(velo, date_dir, int(camera[-1]))
    return NoDepth()
