"""Split files in every format they come in, auto-detected.

The authors' lists and the common Eigen test list ship in ``split_files/`` and are selected by
name (``SPLIT_NAMES``; what each one is: docs/release.md, "Split files").

Formats (one entry per line, blank lines ignored):

* ``train_video`` — ``DATE/DRIVE/image_0X CHUNK`` (the authors' ``eigen_train_video.txt``,
  ``eigen_val_video.txt``): training rows, a sequence and a 50-frame chunk index. Rows may
  repeat (a repeated row is drawn more often), so they are kept as a list.
* ``drives`` — ``DATE/DRIVE/`` (``eigen_test.txt``, ``eigen_test_tmpr.txt``): whole drives,
  any camera.
* ``image_paths`` — ``DATE/DRIVE/image_0X/data/NNNNNNNNNN.png`` (``eigen_test_first_frame.txt``).
* ``monodepth`` — ``DATE/DRIVE FRAME l|r`` (``test_files.txt``; l = image_02, r = image_03).

Every format turns into ``SplitKey(date, drive, camera, frame)`` keys, with ``camera`` or
``frame`` None where the format does not say (None matches anything).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

from flowgru.errors import DataError

_SIDE = {"l": "image_02", "r": "image_03"}
_PATTERNS: dict[str, re.Pattern[str]] = {
    "train_video": re.compile(
        r"^(?P<date>[^/\s]+)/(?P<drive>[^/\s]+)/(?P<camera>image_0[0-3])\s+(?P<chunk>\d+)$"
    ),
    "drives": re.compile(r"^(?P<date>[^/\s]+)/(?P<drive>[^/\s]+)/?$"),
    "image_paths": re.compile(
        r"^(?P<date>[^/\s]+)/(?P<drive>[^/\s]+)/(?P<camera>image_0[0-3])/data/(?P<frame>\d+)\.(png|jpg)$"
    ),
    "monodepth": re.compile(
        r"^(?P<date>[^/\s]+)/(?P<drive>[^/\s]+)\s+(?P<frame>\d+)\s+(?P<side>[lr])$"
    ),
}


class SplitKey(NamedTuple):
    date: str
    drive: str
    camera: str | None
    frame: int | None

    @property
    def sequence_key(self) -> str | None:
        """``DATE/DRIVE/image_0X`` (the Sequence key) when the camera is known."""
        return None if self.camera is None else f"{self.date}/{self.drive}/{self.camera}"


@dataclass(frozen=True)
class Split:
    """A parsed split file: its format, its keys in file order, and (train_video) chunks."""

    path: Path
    format: str
    entries: list[SplitKey]
    chunks: list[int]  # per entry, for train_video; empty otherwise

    def keys(self) -> set[SplitKey]:
        return set(self.entries)

    def train_rows(self) -> list[tuple[str, int]]:
        """(sequence key, chunk index) rows of a ``train_video`` split, in file order."""
        if self.format != "train_video":
            raise DataError(f"{self.path}: a {self.format} split has no training rows")
        return [(e.sequence_key or "", c) for e, c in zip(self.entries, self.chunks)]

    def contains(self, sequence_key: str, frame: int | None = None) -> bool:
        """Whether a sequence (``DATE/DRIVE/image_0X``), or one of its frames, is in the split."""
        date, drive, camera = sequence_key.strip("/").split("/")[-3:]
        for e in self.entries:
            if (e.date, e.drive) != (date, drive) or e.camera not in (None, camera):
                continue
            if frame is None or e.frame is None or e.frame == frame:
                return True
        return False


def detect_format(line: str) -> str | None:
    for name, pattern in _PATTERNS.items():
        if pattern.match(line.strip()):
            return name
    return None


# Splits shipped with the package (``flowgru/data/split_files/NAME.txt``), selectable by name
# (``--split eigen``); docs/benchmarks.md says where each comes from.
SPLIT_NAMES = (
    "eigen",  # Eigen test split, 697 frames, monodepth format (DATE/DRIVE FRAME l|r)
    "eigen-first-frame",  # the same split as the authors list it (image paths)
    "eigen-test-drives",  # the 28 drives of the Eigen test split
    "eigen-tmpr",  # the authors' 27-drive temporal test split
    "eigen-train-video",  # the authors' training rows (sequence, 50-frame chunk)
    "eigen-val-video",  # the authors' validation rows
)


def split_path(split: str | os.PathLike) -> Path:
    """The file of a split: a shipped split's by name, else ``split`` as a path."""
    if isinstance(split, str) and split in SPLIT_NAMES:
        return Path(__file__).with_name("split_files") / f"{split}.txt"
    return Path(split)


def read_split(path: str | os.PathLike) -> Split:
    """Parse a split file (or a shipped split by name, ``SPLIT_NAMES``), detecting its format
    from the first entry; DataError on bad lines."""
    path = split_path(path)
    try:
        lines = path.read_text(encoding="utf-8-sig").splitlines()  # a BOM (Windows editors)
    except FileNotFoundError:
        shipped = ", ".join(SPLIT_NAMES)
        raise DataError(f"{path}: split file not found (shipped splits: {shipped})") from None
    except UnicodeDecodeError as exc:
        raise DataError(f"{path}: split file is not UTF-8 text ({exc.reason})") from None
    except OSError as exc:
        raise DataError(f"{path}: split file unreadable ({exc.strerror or exc})") from None
    rows = [(n, line.strip()) for n, line in enumerate(lines, 1) if line.strip()]
    if not rows:
        raise DataError(f"{path}: split file is empty")
    fmt = detect_format(rows[0][1])
    if fmt is None:
        raise DataError(f"{path}: line {rows[0][0]} matches no known split format: {rows[0][1]!r}")
    pattern = _PATTERNS[fmt]
    entries: list[SplitKey] = []
    chunks: list[int] = []
    for number, line in rows:
        m = pattern.match(line)
        if m is None:
            raise DataError(
                f"{path}: line {number} is not in the {fmt} format of line {rows[0][0]}: {line!r}"
            )
        groups = m.groupdict()
        camera = groups.get("camera") or (_SIDE[groups["side"]] if groups.get("side") else None)
        frame = int(groups["frame"]) if groups.get("frame") else None
        entries.append(SplitKey(groups["date"], groups["drive"], camera, frame))
        if fmt == "train_video":
            chunks.append(int(groups["chunk"]))
    return Split(path, fmt, entries, chunks)


def split_keys(path: str | os.PathLike) -> set[SplitKey]:
    """The set of (date, drive, camera, frame) keys of any split file (None = unspecified)."""
    return read_split(path).keys()
