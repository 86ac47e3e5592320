"""TUM RGB-D and Bonn RGB-D Dynamic (the same file format).

    ROOT/<sequence>/rgb.txt          "timestamp filename" per line ('#' comments)
    ROOT/<sequence>/depth.txt        the same for the depth PNGs
    ROOT/<sequence>/groundtruth.txt  "timestamp tx ty tz qx qy qz qw": the colour camera's
                                     optical centre and orientation in the world
    ROOT/<sequence>/rgb/*.png, depth/*.png   640×480; depth uint16, value / 5000 = metres

Colour and depth frames are paired as TUM's ``associate.py`` does: every pair closer than
``max_difference`` (0.02 s) is a candidate, the closest candidates are taken first, each
timestamp at most once; frames are then in colour-timestamp order, numbered 0, 1, 2, ... and
named by the colour file's stem (predictions ``PRED/<sequence>/<stem>.*`` or one
``PRED/<sequence>.npz``). A frame's pose is the ground-truth line nearest to its colour
timestamp within ``max_difference`` (TAE fails naming the frame where there is none).

Intrinsics (fx, fy, cx, cy): ``<sequence>/intrinsics.txt`` (four numbers) when present;
else TUM: 525, 525, 319.5, 239.5 (the default of the OpenNI registration the depth maps went
through, which TUM's own point-cloud tools use); Bonn: 542.822841, 542.576870, 315.593520,
237.756098 (the dataset's calibration).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from flowgru.data.benchmarks.common import (
    FileDepth,
    FixedPoses,
    FrameCamera,
    intrinsics,
    pick,
    read_depth_png,
)
from flowgru.data.sequence import Sequence, png_size
from flowgru.errors import DataError

DEPTH_SCALE = 5000.0
MAX_DIFFERENCE = 0.02
TUM_K = (525.0, 525.0, 319.5, 239.5)
BONN_K = (542.822841, 542.576870, 315.593520, 237.756098)


def read_list(path: Path, columns: int) -> list[tuple[float, list[str]]]:
    """``(timestamp, other columns)`` of a TUM list file, comments skipped."""
    if not path.is_file():
        raise DataError(f"{path}: not found (a TUM / Bonn sequence needs it)")
    rows = []
    for number, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.replace(",", " ").split()
        if len(parts) < columns:
            raise DataError(f"{path}:{number}: expected {columns} columns, got {len(parts)}")
        try:
            rows.append((float(parts[0]), parts[1:columns]))
        except ValueError:
            raise DataError(f"{path}:{number}: timestamp {parts[0]!r} is not a number") from None
    return rows


def associate(
    first: list[float], second: list[float], max_difference: float = MAX_DIFFERENCE
) -> list[tuple[int, int]]:
    """Index pairs ``(i, j)`` matching ``first[i]`` to ``second[j]``: candidates closer than
    ``max_difference``, closest first, each index once; sorted by ``i``."""
    a = np.asarray(first, dtype=np.float64)
    order = np.argsort(np.asarray(second, dtype=np.float64), kind="stable")
    b = np.asarray(second, dtype=np.float64)[order]
    candidates = []
    for i, t in enumerate(a):
        lo, hi = np.searchsorted(b, t - max_difference), np.searchsorted(b, t + max_difference)
        for k in range(lo, hi):
            d = abs(t - b[k])
            if d < max_difference:
                candidates.append((d, i, int(order[k])))
    candidates.sort()
    used_a, used_b, pairs = set(), set(), []
    for _, i, j in candidates:
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            pairs.append((i, j))
    return sorted(pairs)


def quaternion_pose(values) -> np.ndarray:
    """4×4 camera-to-world of ``tx ty tz qx qy qz qw`` (the quaternion normalised)."""
    tx, ty, tz, qx, qy, qz, qw = (float(v) for v in values)
    q = np.array([qw, qx, qy, qz])
    n = np.linalg.norm(q)
    if not n > 0 or not np.isfinite(n):
        raise ValueError("zero or non-finite quaternion")
    w, x, y, z = q / n
    T = np.eye(4)
    T[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    T[:3, 3] = (tx, ty, tz)
    return T


def _intrinsics(seq_dir: Path, kind: str) -> np.ndarray:
    override = seq_dir / "intrinsics.txt"
    if override.is_file():
        try:
            values = [float(v) for v in override.read_text().split()]
        except ValueError:
            values = []
        if len(values) != 4:
            raise DataError(f"{override}: expected four numbers fx fy cx cy")
        return intrinsics(*values)
    return intrinsics(*(BONN_K if kind == "bonn" else TUM_K))


def _depth(path: Path) -> np.ndarray:
    return read_depth_png(path, DEPTH_SCALE)


def read_tum_sequence(
    seq_dir: str | os.PathLike,
    *,
    kind: str = "tum",
    max_frames: int | None = None,
    start: int = 0,
    max_difference: float = MAX_DIFFERENCE,
) -> Sequence:
    seq_dir = Path(seq_dir)
    rgb = read_list(seq_dir / "rgb.txt", 2)
    depth = read_list(seq_dir / "depth.txt", 2)
    pairs = associate([t for t, _ in rgb], [t for t, _ in depth], max_difference)
    if not pairs:
        raise DataError(
            f"{seq_dir}: no colour frame of rgb.txt has a depth frame of depth.txt within "
            f"{max_difference} s"
        )
    pairs = pick(pairs, max_frames, start=start)
    frames = list(range(len(pairs)))
    images = {f: seq_dir / rgb[i][1][0] for f, (i, _) in zip(frames, pairs, strict=True)}
    depth_paths = {f: seq_dir / depth[j][1][0] for f, (_, j) in zip(frames, pairs, strict=True)}
    for path in (images[0], depth_paths[0]):
        if not path.is_file():
            raise DataError(f"{path}: listed in {seq_dir.name}'s lists but not found")
    size = png_size(images[0])
    depth_size = png_size(depth_paths[0])
    if size is None or depth_size is None:
        raise DataError(f"{seq_dir}: colour and depth frames must be PNGs")
    gt_path = seq_dir / "groundtruth.txt"
    poses: dict[int, np.ndarray] = {}
    if gt_path.is_file():
        gt = read_list(gt_path, 8)
        gt_times = np.array([t for t, _ in gt])
        order = np.argsort(gt_times)
        gt_times = gt_times[order]
        for f, (i, _) in zip(frames, pairs, strict=True):
            t = rgb[i][0]
            k = int(np.searchsorted(gt_times, t))
            near = [n for n in (k - 1, k) if 0 <= n < len(gt_times)]
            best = min(near, key=lambda n: abs(gt_times[n] - t))
            if abs(gt_times[best] - t) < max_difference:
                try:
                    poses[f] = quaternion_pose(gt[order[best]][1])
                except ValueError as exc:
                    raise DataError(f"{gt_path}: bad pose at {gt_times[best]} ({exc})") from None
    camera = FrameCamera(
        _intrinsics(seq_dir, kind),
        depth_size,
        tuple(frames),
        FixedPoses(poses, str(gt_path), "colour frame"),
    )
    return Sequence(
        key=seq_dir.name,
        frames=frames,
        images=images,
        size=size,
        rel_dir=Path(seq_dir.name),
        name_format="{frame:06d}",
        depth=FileDepth(depth_paths, _depth, depth_size),
        kind=kind,
        camera=camera,
        names={f: images[f].stem for f in frames},
    )


def is_tum_sequence(folder: Path) -> bool:
    return (folder / "rgb.txt").is_file() and (folder / "depth.txt").is_file()


def list_tum_sequences(
    root: str | os.PathLike,
    *,
    kind: str = "tum",
    max_frames: int | None = None,
    start: int = 0,
    scenes: list[str] | None = None,
) -> list[Sequence]:
    """Every sequence folder of ``root`` (or ``root`` itself), sorted; ``scenes`` restricts
    them by name."""
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root}: data root not found")
    folders = (
        [root]
        if is_tum_sequence(root)
        else sorted(p for p in root.iterdir() if p.is_dir() and is_tum_sequence(p))
    )
    if scenes is not None:
        missing = sorted(set(scenes) - {p.name for p in folders})
        if missing:
            raise DataError(f"{root}: sequence(s) {', '.join(missing)} not found")
        folders = [p for p in folders if p.name in scenes]
    if not folders:
        raise DataError(f"{root}: no sequence with rgb.txt and depth.txt found")
    return [read_tum_sequence(p, kind=kind, max_frames=max_frames, start=start) for p in folders]
