"""Shot cuts: where a stream's memory (FlowGRU's state, the stabiliser's map) must start anew.

A cut between frames t−1 and t is declared from two cheap cues, both computed on images
downsampled to at most ``ANALYSIS_WIDTH`` pixels wide:

- colour-histogram distance: the Bhattacharyya distance (0 = same, 1 = disjoint) between
  8×8×8-bin RGB histograms of the two frames;
- flow failure: the fraction of pixels whose colour the backward flow does not explain,
  ``mean_c |I^t − W(I^{t−1}; O)| > photo_threshold`` (grey levels), pixels whose flow target
  leaves the image excluded. Within a shot a good flow explains almost every pixel; across
  a cut there is no correspondence and most pixels fail.

A cut is declared when the flow fails for at least ``fail_threshold`` (0.1) of the pixels
and the histograms differ by at least ``hist_low`` (0.2), or when either cue alone is
extreme (histogram distance ≥ ``hist_high`` = 0.5, flow failure ≥ ``fail_high`` = 0.5).
On the unseen synthetic drives (416×128, DIS medium), pairs inside a drive reach at most a
distance of 0.13 and a failure of 0.03; the 20 cuts between two different drives at least
0.27 and 0.16: the thresholds sit between, with margin on both sides.

``Cuts`` applies a mode (``auto``, ``off``, or a file of frame indices) to a stream and
records the cuts it found per sequence.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from flowgru.errors import ConfigError, DataError

ANALYSIS_WIDTH = 160
BINS = 8


def colour_histogram(rgb: np.ndarray) -> np.ndarray:
    hist = cv2.calcHist([rgb], [0, 1, 2], None, [BINS] * 3, [0, 256] * 3)
    return cv2.normalize(hist, hist).astype(np.float32)


def _small(image: np.ndarray) -> tuple[np.ndarray, float]:
    h, w = image.shape[:2]
    if w <= ANALYSIS_WIDTH:
        return image, 1.0
    scale = ANALYSIS_WIDTH / w
    size = (ANALYSIS_WIDTH, max(1, round(h * scale)))
    return cv2.resize(image, size, interpolation=cv2.INTER_AREA), scale


@dataclass
class CutDetector:
    """``detector(prev_rgb, rgb, flow) -> bool``; ``scores`` gives the two cues."""

    hist_low: float = 0.2
    hist_high: float = 0.5
    fail_threshold: float = 0.1
    fail_high: float = 0.5
    photo_threshold: float = 30.0

    def scores(
        self, prev_rgb: np.ndarray, rgb: np.ndarray, flow: np.ndarray
    ) -> tuple[float, float]:
        """(histogram distance, flow-failure fraction) of the pair."""
        prev, _ = _small(prev_rgb)
        cur, scale = _small(rgb)
        dist = float(
            cv2.compareHist(
                colour_histogram(prev), colour_histogram(cur), cv2.HISTCMP_BHATTACHARYYA
            )
        )
        h, w = cur.shape[:2]
        f = flow
        if f.shape[:2] != (h, w):
            f = cv2.resize(flow, (w, h), interpolation=cv2.INTER_AREA) * np.float32(scale)
        xs = np.arange(w, dtype=np.float32)[None, :] + f[..., 0]
        ys = np.arange(h, dtype=np.float32)[:, None] + f[..., 1]
        inside = (xs >= 0) & (xs <= w - 1) & (ys >= 0) & (ys <= h - 1)
        warped = cv2.remap(prev, xs, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        diff = np.abs(cur.astype(np.int16) - warped.astype(np.int16)).mean(axis=2)
        n = int(inside.sum())
        fail = float((diff[inside] > self.photo_threshold).sum()) / n if n else 1.0
        return dist, fail

    def __call__(self, prev_rgb: np.ndarray, rgb: np.ndarray, flow: np.ndarray) -> bool:
        dist, fail = self.scores(prev_rgb, rgb, flow)
        if dist >= self.hist_high or fail >= self.fail_high:
            return True
        return fail >= self.fail_threshold and dist >= self.hist_low


def read_cut_entries(path: str | os.PathLike) -> list[tuple[int, str | None, int]]:
    """The entries of a cut file as ``(line number, KEY or None, INDEX)``: one per line,
    ``INDEX`` (for every sequence) or ``KEY INDEX``; INDEX is the 0-based position of the
    first frame of the new shot. ``#`` starts a comment."""
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8-sig").splitlines()  # a BOM, as split files
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: cut file unreadable ({exc})") from None
    entries: list[tuple[int, str | None, int]] = []
    for number, line in enumerate(lines, 1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        parts = text.split()
        try:
            index = int(parts[-1])
        except ValueError:
            index = -1
        if len(parts) > 2 or index < 1:
            raise DataError(
                f"{path}: line {number} is not 'INDEX' or 'KEY INDEX' with INDEX >= 1: "
                f"{text[:60]!r}"
            )
        entries.append((number, parts[0] if len(parts) == 2 else None, index))
    return entries


def read_cut_file(path: str | os.PathLike) -> dict[str | None, set[int]]:
    """Cuts listed in a text file (:func:`read_cut_entries`) by sequence key (None: every
    sequence)."""
    cuts: dict[str | None, set[int]] = {}
    for _, key, index in read_cut_entries(path):
        cuts.setdefault(key, set()).add(index)
    return cuts


def check_cut_option(option: str | None, flag: str = "--cuts") -> None:
    """Before any work: ``auto``, ``off`` or a readable cut file (its lines parsed), else an
    error naming the file (a missing file is named as such, not blamed on an output)."""
    option = "auto" if option is None else str(option)
    if option in ("auto", "off"):
        return
    path = Path(option)
    if not path.exists():
        raise ConfigError(
            f"{path}: {flag} file not found ({flag} takes auto, off or a file of frame indices)"
        )
    if path.is_dir():
        raise ConfigError(f"{path}: {flag} is a folder, expected a file of frame indices")
    if not path.is_file():  # /dev/zero, a FIFO: would be read without end
        raise ConfigError(f"{path}: {flag} is not a regular file, expected a file of frame indices")
    read_cut_entries(path)


def unused_cuts(path: str | os.PathLike, sequences: dict[str, int | None]) -> str | None:
    """One line naming the entries of the cut file ``path`` that apply to no frame of
    ``sequences`` (key -> frame count, None where unknown): a KEY that names no sequence, an
    INDEX at or past the last frame of its sequence (of every sequence, for an entry without
    KEY). None when every entry applies somewhere."""
    from flowgru.outputs import show

    known = [n for n in sequences.values() if n is not None]
    longest = None if len(known) < len(sequences) or not known else max(known)
    problems = []
    for number, key, index in read_cut_entries(path):
        entry = f"line {number} ({key + ' ' if key else ''}{index})"
        if key is not None and key not in sequences:
            problems.append(f"{entry} names no sequence of this input")
            continue
        count = sequences[key] if key is not None else longest
        if count is not None and index >= count:
            what = f"{key}'s" if key is not None else "every sequence's"
            problems.append(f"{entry} lies past {what} last frame (position {count - 1})")
    if not problems:
        return None
    keys = ", ".join(sorted(sequences)[:4]) + (", ..." if len(sequences) > 4 else "")
    return (
        f"{show(path)}: {'; '.join(problems[:5])}{'; ...' if len(problems) > 5 else ''}: "
        f"{'this cut is' if len(problems) == 1 else f'these {len(problems)} cuts are'} not "
        f"applied (the input's sequences: {keys}; INDEX is a frame's 0-based position in its "
        "sequence, not the number in its file name)"
    )


@dataclass
class Cuts:
    """A cut policy for one run: ``auto`` (the detector), ``off``, or a file of indices.

    ``begin(key)`` before each sequence, ``check(index, prev_rgb, rgb, flow)`` for each frame
    after the first (True: a new shot starts at ``index``), ``end()`` → the indices found.
    """

    mode: str = "auto"
    detector: CutDetector = field(default_factory=CutDetector)
    listed: dict[str | None, set[int]] = field(default_factory=dict)
    key: str | None = None
    found: list[int] = field(default_factory=list)
    source: str = "auto"

    @classmethod
    def from_option(cls, option: str | None) -> Cuts | None:
        """``auto`` / ``off`` / a file path (``--cuts``); None for ``off``."""
        option = "auto" if option is None else str(option)
        if option == "off":
            return None
        if option == "auto":
            return cls()
        check_cut_option(option)
        return cls(mode="file", listed=read_cut_file(option), source=str(option))

    def begin(self, key: str | None) -> None:
        self.key, self.found = key, []

    def check(self, index: int, prev_rgb: np.ndarray, rgb: np.ndarray, flow: np.ndarray) -> bool:
        if self.mode == "file":
            cut = index in self.listed.get(None, set()) or index in self.listed.get(self.key, set())
        else:
            cut = bool(self.detector(prev_rgb, rgb, flow))
        if cut:
            self.found.append(index)
        return cut

    def end(self) -> list[int]:
        found, self.found = self.found, []
        return found
