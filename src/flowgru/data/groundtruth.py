"""One entry point for every data root: ``list_sequences(root)``.

A root with ``leftImg8bit_sequence/`` is Cityscapes; otherwise a KITTI raw layout (real
KITTI, or synthetic drives, which use DATE ``2000_01_01``). Each returned ``Sequence`` gives
frames, images, ground truth depth (H×W float32 metres, 0 = invalid) and the prediction
layout (``relative_path``). This module is a contract used by the evaluation code.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

from flowgru.data.cityscapes import is_cityscapes_root, list_cityscapes_sequences
from flowgru.data.kitti import is_kitti_root, list_kitti_sequences
from flowgru.data.sequence import Sequence
from flowgru.errors import ConfigError, DataError

__all__ = [
    "Sequence",
    "check_not_a_data_root",
    "detect_layout",
    "ground_truth_sources",
    "list_sequences",
]


def detect_layout(root: str | os.PathLike) -> str:
    """``"cityscapes"`` or ``"kitti"``; a DataError when ``root`` is neither."""
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root}: data root not found")
    if is_cityscapes_root(root):
        return "cityscapes"
    if is_kitti_root(root):
        return "kitti"
    raise DataError(
        f"{root}: neither a KITTI raw layout (DATE/DRIVE/image_0X/data/*.png) nor Cityscapes "
        "(leftImg8bit_sequence/)"
    )


def check_not_a_data_root(folder: str | os.PathLike, flag: str = "--out") -> None:
    """ConfigError (before any work) when the output folder ``folder`` is a data root (KITTI
    raw, synthetic or Cityscapes layout): a command's outputs among its drives (demo's
    ``tdt.png``, stabilize's ``depth/``) would make the root unreadable as an input (an image
    folder and a root at once) or be taken for its data."""
    folder = Path(folder)
    if not folder.is_dir():
        return
    layout = "Cityscapes" if is_cityscapes_root(folder) else "KITTI raw / synthetic"
    if layout == "Cityscapes" or is_kitti_root(folder):
        from flowgru.outputs import show

        raise ConfigError(
            f"{show(folder)}: {flag} is a data root ({layout} layout): outputs written among "
            f"its drives would be read as data; choose another {flag} (e.g. a folder beside it)"
        )


def list_sequences(
    root: str | os.PathLike, gt_root: str | os.PathLike | None = None, gt: str = "auto"
) -> list[Sequence]:
    """All sequences of a KITTI raw / synthetic / Cityscapes root, sorted by key.

    ``gt_root`` (KITTI only): a separate depth-annotation tree ``GT_ROOT/{train,val}/DRIVE/...``.
    ``gt`` (KITTI only): ``auto`` | ``annotated`` | ``velodyne`` | ``none``.
    """
    if detect_layout(root) == "cityscapes":
        return list_cityscapes_sequences(root)
    return list_kitti_sequences(root, gt_root=gt_root, gt=gt)


def ground_truth_sources(sequences: Iterable[Sequence]) -> dict[str, int]:
    """The sequences with ground truth, counted by its source: ``annotated`` (KITTI's depth
    annotations, a synthetic root's maps), ``velodyne`` (projected sweeps), or the reader's
    class name (Cityscapes' disparity, a benchmark's files)."""
    names = {"AnnotatedDepth": "annotated", "VelodyneDepth": "velodyne"}
    counts: dict[str, int] = {}
    for seq in sequences:
        kind = type(seq.depth).__name__
        if kind != "NoDepth":
            counts[names.get(kind, kind)] = counts.get(names.get(kind, kind), 0) + 1
    return counts
