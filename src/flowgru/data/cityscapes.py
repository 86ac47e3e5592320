"""Cityscapes video snippets with depth from disparity.

Layout (the real release): ``ROOT/leftImg8bit_sequence/SPLIT/CITY/CITY_SEQ_FRAME_leftImg8bit.png``
(30-frame snippets), ``ROOT/disparity/SPLIT/CITY/CITY_SEQ_FRAME_disparity.png`` (uint16) and
``ROOT/camera/SPLIT/CITY/CITY_SEQ_FRAME_camera.json``. In the real data only the 20th frame of
each snippet has a disparity map; depth is given for every frame whose map exists.

Disparity: ``d = (p − 1) / 256`` for ``p > 0`` (``p = 0`` is invalid), depth ``= baseline · fx / d``
with ``extrinsic.baseline`` and ``intrinsic.fx`` from the camera file of that frame (or, when
that frame has none, from any camera file of the same snippet). ``p = 1`` (zero disparity) has
no finite depth and is marked invalid.

A (city, seq) pair that holds several runs of consecutive frames (Cityscapes val cities have
several snippets per sequence number) becomes one sequence per run; the key is then
``leftImg8bit_sequence/SPLIT/CITY/CITY_SEQ_FIRSTFRAME`` instead of ``.../CITY/CITY_SEQ``.
"""

from __future__ import annotations

import json
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from flowgru.data.naming import natural_key, natural_sorted
from flowgru.data.sequence import Sequence, check_frames
from flowgru.errors import DataError
from flowgru.io.png_check import read_png_unchanged

_NAME = re.compile(r"^(?P<city>.+)_(?P<seq>\d{6})_(?P<frame>\d{6})_leftImg8bit\.png$")


def is_cityscapes_root(root: Path) -> bool:
    return (Path(root) / "leftImg8bit_sequence").is_dir()


def read_camera(path: Path) -> tuple[float, float]:
    """(baseline in metres, fx in pixels) from a Cityscapes camera JSON file."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        baseline, fx = float(data["extrinsic"]["baseline"]), float(data["intrinsic"]["fx"])
    except FileNotFoundError:
        raise DataError(f"{path}: camera file not found") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: camera file is not valid JSON ({exc})") from None
    except (KeyError, TypeError, ValueError) as exc:
        raise DataError(
            f"{path}: camera file lacks extrinsic.baseline / intrinsic.fx ({exc})"
        ) from None
    for name, value in (("extrinsic.baseline", baseline), ("intrinsic.fx", fx)):
        if not (math.isfinite(value) and value > 0):  # every depth would be NaN, <= 0 or inf
            raise DataError(f"{path}: camera file's {name} is {value!r}; it must be > 0 and finite")
    return baseline, fx


def disparity_to_depth(raw: np.ndarray, baseline: float, fx: float) -> np.ndarray:
    """Depth in metres (0 = invalid) from a raw uint16 Cityscapes disparity map."""
    raw = np.asarray(raw)
    disp = (raw.astype(np.float64) - 1.0) / 256.0
    valid = (raw > 0) & (disp > 0)
    depth = np.zeros(raw.shape, dtype=np.float64)
    depth[valid] = baseline * fx / disp[valid]
    return depth.astype(np.float32)


def read_disparity(path: Path) -> np.ndarray:
    raw = read_png_unchanged(path, "disparity PNG")
    if raw.ndim != 2 or raw.dtype != np.uint16:
        raise DataError(
            f"{path}: expected a uint16 single-channel disparity PNG, got {raw.dtype} {raw.shape}"
        )
    return raw


@dataclass(frozen=True)
class DisparityDepth:
    """Per-frame depth from disparity maps of one snippet."""

    disparity_dir: Path
    camera_dir: Path
    prefix: str  # CITY_SEQ

    def _name(self, frame: int, suffix: str) -> str:
        return f"{self.prefix}_{frame:06d}_{suffix}"

    def disparity_path(self, frame: int) -> Path:
        return self.disparity_dir / self._name(frame, "disparity.png")

    def camera_path(self, frame: int) -> Path:
        own = self.camera_dir / self._name(frame, "camera.json")
        if own.is_file():
            return own
        others = natural_sorted(self.camera_dir.glob(f"{self.prefix}_*_camera.json"))
        return others[0] if others else own

    def has(self, frame: int) -> bool:
        return self.disparity_path(frame).is_file()

    def read(self, frame: int, height: int, width: int) -> np.ndarray | None:
        path = self.disparity_path(frame)
        raw = read_disparity(path)
        if raw.shape != (height, width):
            raise DataError(
                f"{path}: disparity is {raw.shape[1]}x{raw.shape[0]}, frames are {width}x{height}"
            )
        baseline, fx = read_camera(self.camera_path(frame))
        return disparity_to_depth(raw, baseline, fx)


def list_cityscapes_sequences(
    root: str | os.PathLike, splits: tuple[str, ...] | None = None, check_sizes: bool = True
) -> list[Sequence]:
    """One sequence per run of consecutive frames of each (split, city, seq), sorted by key."""
    root = Path(root)
    base = root / "leftImg8bit_sequence"
    if not base.is_dir():
        raise DataError(f"{root}: no leftImg8bit_sequence folder (not a Cityscapes root)")
    sequences: list[Sequence] = []
    for split_dir in natural_sorted(p for p in base.iterdir() if p.is_dir()):
        if splits is not None and split_dir.name not in splits:
            continue
        for city_dir in natural_sorted(p for p in split_dir.iterdir() if p.is_dir()):
            groups: dict[str, dict[int, Path]] = {}
            for path in city_dir.iterdir():
                match = _NAME.match(path.name)
                if match:
                    prefix = f"{match['city']}_{match['seq']}"
                    groups.setdefault(prefix, {})[int(match["frame"])] = path
            for prefix, files in sorted(groups.items(), key=lambda item: natural_key(item[0])):
                runs = _runs(sorted(files))
                for run in runs:
                    run_files = {f: files[f] for f in run}
                    size = check_frames(run, run_files, check_sizes)
                    name = prefix if len(runs) == 1 else f"{prefix}_{run[0]:06d}"
                    rel = Path(split_dir.name, city_dir.name)
                    sequences.append(
                        Sequence(
                            key=f"leftImg8bit_sequence/{split_dir.name}/{city_dir.name}/{name}",
                            frames=run,
                            images=run_files,
                            size=size,
                            rel_dir=rel,
                            name_format=prefix + "_{frame:06d}",
                            depth=DisparityDepth(
                                root / "disparity" / rel, root / "camera" / rel, prefix
                            ),
                            kind="cityscapes",
                        )
                    )
    return sequences


def _runs(frames: list[int]) -> list[list[int]]:
    runs: list[list[int]] = []
    for frame in frames:
        if runs and frame == runs[-1][-1] + 1:
            runs[-1].append(frame)
        else:
            runs.append([frame])
    return runs
