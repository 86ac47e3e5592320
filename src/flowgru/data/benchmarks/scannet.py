"""ScanNet as exported by its SensReader: one folder per scene.

    ROOT/<scene>/color/<i>.jpg             colour frames (1296×968 in ScanNet v2)
    ROOT/<scene>/depth/<i>.png             uint16 depth in millimetres (640×480), 0 = none
    ROOT/<scene>/pose/<i>.txt              4×4 camera-to-world pose (``-inf`` rows: invalid)
    ROOT/<scene>/intrinsic/intrinsic_depth.txt   4×4; fx, fy, cx, cy of the depth maps

``<i>`` is the frame index the export wrote (every ``frame_skip``-th frame of the .sens
file). Frames are sorted by ``int(i)``; a scene's sequence numbers them 0, 1, 2, ... in that
order and names each by its ``<i>`` (predictions go to ``PRED/<scene>/<i>.png`` etc., or one
``PRED/<scene>.npz`` with a map per frame of the clip). Depth and pose files are paired with
the colour frame of the same ``<i>``; a colour frame without its depth PNG has no ground truth.
"""

from __future__ import annotations

import os
from pathlib import Path

from flowgru.data.benchmarks.common import (
    FileDepth,
    FrameCamera,
    PoseFiles,
    pick,
    read_depth_png,
    read_matrix,
)
from flowgru.data.sequence import Sequence, image_size, png_size
from flowgru.errors import DataError

DEPTH_SCALE = 1000.0  # uint16 millimetres


def is_scannet_scene(folder: Path) -> bool:
    return (folder / "color").is_dir() and (folder / "depth").is_dir()


def _indices(folder: Path, ext: str) -> dict[int, Path]:
    out = {}
    for path in folder.glob(f"*{ext}"):
        try:
            out[int(path.stem)] = path
        except ValueError:
            continue
    return out


def _depth(path: Path):
    return read_depth_png(path, DEPTH_SCALE)


def read_scannet_scene(
    scene_dir: str | os.PathLike,
    *,
    max_frames: int | None = None,
    stride: int = 1,
    key: str | None = None,
) -> Sequence:
    """One scene's sequence: the first ``max_frames`` of every ``stride``-th colour frame."""
    scene_dir = Path(scene_dir)
    if not is_scannet_scene(scene_dir):
        raise DataError(f"{scene_dir}: not a ScanNet scene (expected color/ and depth/ folders)")
    colour = _indices(scene_dir / "color", ".jpg")
    if not colour:
        raise DataError(f"{scene_dir / 'color'}: no <i>.jpg colour frames")
    chosen = pick(sorted(colour), max_frames, stride)
    depth_files = _indices(scene_dir / "depth", ".png")
    frames = list(range(len(chosen)))
    images = {f: colour[i] for f, i in zip(frames, chosen, strict=True)}
    depth_paths = {
        f: depth_files[i] for f, i in zip(frames, chosen, strict=True) if i in depth_files
    }
    if not depth_paths:
        raise DataError(f"{scene_dir / 'depth'}: no depth PNG for the chosen colour frames")
    first_depth = depth_paths[min(depth_paths)]
    depth_size = png_size(first_depth)
    if depth_size is None:
        raise DataError(f"{first_depth}: not a PNG")
    K = read_matrix(scene_dir / "intrinsic" / "intrinsic_depth.txt", 4, 4, "depth intrinsics")

    index = dict(zip(frames, chosen, strict=True))
    poses = PoseFiles({f: scene_dir / "pose" / f"{i}.txt" for f, i in index.items()})
    name = key or scene_dir.name
    return Sequence(
        key=name,
        frames=frames,
        images=images,
        size=image_size(images[0]),
        rel_dir=Path(name),
        name_format="{frame}",
        depth=FileDepth(depth_paths, _depth, depth_size),
        kind="scannet",
        camera=FrameCamera(K[:3, :3].copy(), depth_size, tuple(frames), poses),
        names={f: str(i) for f, i in index.items()},
    )


def list_scannet_sequences(
    root: str | os.PathLike,
    *,
    scenes: int | None = None,
    max_frames: int | None = None,
    stride: int = 1,
) -> list[Sequence]:
    """The first ``scenes`` scene folders of ``root`` in sorted order (or ``root`` itself
    when it is one scene)."""
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root}: ScanNet root not found")
    if is_scannet_scene(root):
        return [read_scannet_scene(root, max_frames=max_frames, stride=stride)]
    folders = sorted(p for p in root.iterdir() if p.is_dir() and is_scannet_scene(p))
    if not folders:
        raise DataError(f"{root}: no ScanNet scene (<scene>/color/, <scene>/depth/) found")
    folders = folders if scenes is None else folders[:scenes]
    return [read_scannet_scene(p, max_frames=max_frames, stride=stride) for p in folders]
