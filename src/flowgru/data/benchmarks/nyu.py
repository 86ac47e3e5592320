"""NYU Depth V2 as video: the synchronised, registered sequences of the "sync" release that
BTS and later monocular-depth code train on (derived from NYU's raw dataset with its toolbox).

    ROOT/<scene>/rgb_NNNNN.jpg          colour, 640×480
    ROOT/<scene>/sync_depth_NNNNN.png   uint16 depth in millimetres, registered to the colour

A folder ``ROOT/sync/`` is looked into when ``ROOT`` itself holds no scene. Frames are sorted
by NNNNN and numbered 0, 1, 2, ...; predictions are named by the colour stem
(``PRED/<scene>/rgb_NNNNN.*``) or one ``PRED/<scene>.npz``. The release has no camera poses,
so TAE is not available (the sequences carry no camera). NYU's raw dataset itself
(``r-*.ppm`` / ``d-*.pgm`` Kinect dumps) is not read: its depth needs the toolbox's
conversion and registration.
"""

from __future__ import annotations

import os
from pathlib import Path

from flowgru.data.benchmarks.common import FileDepth, pick, read_depth_png
from flowgru.data.sequence import Sequence, image_size, png_size
from flowgru.errors import DataError

DEPTH_SCALE = 1000.0


def _numbered(folder: Path, prefix: str, ext: str) -> dict[int, Path]:
    out = {}
    for path in folder.glob(f"{prefix}*{ext}"):
        try:
            out[int(path.stem[len(prefix) :])] = path
        except ValueError:
            continue
    return out


def is_nyu_scene(folder: Path) -> bool:
    return any(folder.glob("rgb_*.jpg")) and any(folder.glob("sync_depth_*.png"))


def _depth(path: Path):
    return read_depth_png(path, DEPTH_SCALE)


def read_nyu_scene(scene_dir: str | os.PathLike, *, max_frames: int | None = None) -> Sequence:
    scene_dir = Path(scene_dir)
    colour = _numbered(scene_dir, "rgb_", ".jpg")
    if not colour:
        raise DataError(f"{scene_dir}: no rgb_NNNNN.jpg frames (NYU-v2 sync layout)")
    depth = _numbered(scene_dir, "sync_depth_", ".png")
    chosen = pick(sorted(colour), max_frames)
    frames = list(range(len(chosen)))
    paths = {f: depth[n] for f, n in zip(frames, chosen, strict=True) if n in depth}
    if not paths:
        raise DataError(f"{scene_dir}: no sync_depth_NNNNN.png for the chosen frames")
    size = png_size(paths[min(paths)])
    if size is None:
        raise DataError(f"{paths[min(paths)]}: not a PNG")
    images = {f: colour[n] for f, n in zip(frames, chosen, strict=True)}
    return Sequence(
        key=scene_dir.name,
        frames=frames,
        images=images,
        size=image_size(images[0]),
        rel_dir=Path(scene_dir.name),
        name_format="{frame}",
        depth=FileDepth(paths, _depth, size),
        kind="nyu",
        names={f: images[f].stem for f in frames},
    )


def list_nyu_sequences(
    root: str | os.PathLike, *, max_frames: int | None = None, scenes: int | None = None
) -> list[Sequence]:
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root}: NYU-v2 root not found")
    if is_nyu_scene(root):
        return [read_nyu_scene(root, max_frames=max_frames)]
    base = root / "sync" if (root / "sync").is_dir() else root
    folders = sorted(p for p in base.iterdir() if p.is_dir() and is_nyu_scene(p))
    if not folders:
        raise DataError(f"{root}: no NYU-v2 scene (<scene>/rgb_*.jpg, sync_depth_*.png) found")
    folders = folders if scenes is None else folders[:scenes]
    return [read_nyu_scene(p, max_frames=max_frames) for p in folders]
