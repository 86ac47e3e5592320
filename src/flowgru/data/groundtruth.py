"""One entry point for every data root: ``list_sequences(root)``.

A root with ``leftImg8bit_sequence/`` is Cityscapes; otherwise a KITTI raw layout (real
KITTI, or synthetic drives, which use DATE ``2000_01_01``). Each returned ``Sequence`` gives
frames, images, ground truth depth (H×W float32 metres, 0 = invalid) and the prediction
layout (``relative_path``). This module is a contract used by the evaluation code.
"""

from __future__ import annotations

import os
from pathlib import Path

from flowgru.data.cityscapes import is_cityscapes_root, list_cityscapes_sequences
from flowgru.data.kitti import is_kitti_root, list_kitti_sequences
from flowgru.data.sequence import Sequence
from flowgru.errors import DataError

__all__ = ["Sequence", "list_sequences", "detect_layout"]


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
