"""Readers of the video-depth benchmarks' own layouts, each giving ``Sequence`` objects with
ground-truth depth (metres, at the depth maps' size) and, where the data has them, camera
intrinsics and poses (``Sequence.camera``), so ``flowgru evaluate`` scores them like a KITTI
root.

| layout | module | reads |
| --- | --- | --- |
| ``scannet`` | ``scannet`` | SensReader export: color/, depth/ (mm), pose/, intrinsic/ |
| ``sintel`` | ``sintel`` | MPI Sintel training: clean/ or final/, depth/, camdata_left/ |
| ``tum``, ``bonn`` | ``tum`` | rgb.txt, depth.txt, groundtruth.txt; depth PNG / 5000 |
| ``nyu`` | ``nyu`` | NYU-v2 "sync" sequences: rgb_NNNNN.jpg, sync_depth_NNNNN.png (mm) |
| ``kitti`` | ``flowgru.data.kitti`` | KITTI raw (and synthetic drives) |

``list_layout(layout, root, **options)`` dispatches (docs/benchmarks.md).
"""

from __future__ import annotations

import os

from flowgru.errors import ConfigError

LAYOUTS = ("kitti", "scannet", "sintel", "tum", "bonn", "nyu")


def list_layout(layout: str, root: str | os.PathLike, **options) -> list:
    """The sequences of ``root`` read as ``layout`` (options as the layout's reader)."""
    if layout == "scannet":
        from flowgru.data.benchmarks.scannet import list_scannet_sequences

        return list_scannet_sequences(root, **options)
    if layout == "sintel":
        from flowgru.data.benchmarks.sintel import list_sintel_sequences

        return list_sintel_sequences(root, **options)
    if layout in ("tum", "bonn"):
        from flowgru.data.benchmarks.tum import list_tum_sequences

        return list_tum_sequences(root, kind=layout, **options)
    if layout == "nyu":
        from flowgru.data.benchmarks.nyu import list_nyu_sequences

        return list_nyu_sequences(root, **options)
    if layout == "kitti":
        from flowgru.data.groundtruth import list_sequences

        return list_sequences(root, **options)
    raise ConfigError(f"layout must be one of {', '.join(LAYOUTS)}, got {layout!r}")
