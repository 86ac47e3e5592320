"""Training clips as the authors' release draws them, and the test-time resize.

Training (``ClipDataset``): each row is (sequence key, chunk index). A chunk covers 50 frames of
the sequence starting at ``offset + chunk · 50`` (``offset = 5`` skips the first frames of a
KITTI drive, which have no annotated depth). A sample starts at a random frame inside its
chunk and runs ``length = 20`` consecutive frames; the start is clamped so that the clip
ends at least ``offset`` frames before the end of the sequence (or, for a sequence too short
for that, at its last frame). One random crop (960×320 by default) is drawn per clip and
applied to every frame, flow and depth map of it. Cityscapes (``cityscapes_clips``): 5 frames
per sample from 30-frame snippets, one row per snippet, no offset.

Flow in a clip: ``flows[i]`` is the backward flow of clip frame i into the frame before it.
For clip frame 0 that is its real previous frame in the sequence when one exists (and
``prev_frame`` is that frame, ``has_prev`` True); at the start of a sequence the flow is zeros
and ``prev_frame`` is frame 0 itself. Crop does not change flow vectors (they may point out of
the crop; the warp clamps to the border).

Randomness is a function of (seed, epoch, index) only: the same seed and epoch give the same
clip in any worker and any order; ``set_epoch`` changes the draw.
"""

from __future__ import annotations

import math
from collections.abc import Sequence as Seq
from dataclasses import dataclass
from typing import Any, Protocol

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from flowgru.data.sequence import Sequence
from flowgru.errors import ConfigError, DataError


class FlowSource(Protocol):
    def flow(self, sequence: Sequence, frame: int) -> np.ndarray: ...


@dataclass(frozen=True)
class ClipSpec:
    """Which frames and which crop a sample uses: ``frames`` numbers, crop (x, y, w, h)."""

    key: str
    frames: list[int]
    crop: tuple[int, int, int, int]


def default_rows(
    sequences: Seq[Sequence], chunk: int = 50, offset: int = 5
) -> list[tuple[str, int]]:
    """Every chunk of every sequence: ``ceil((n − 2·offset) / chunk)`` rows (at least one)."""
    rows = []
    for s in sequences:
        count = max(1, math.ceil((len(s) - 2 * offset) / chunk))
        rows += [(s.key, c) for c in range(count)]
    return rows


class ClipDataset(Dataset):
    """Clips of consecutive frames with one crop each (see the module docstring).

    Items: ``frames`` L×3×H×W float32 in [0, 1], ``flows`` L×2×H×W float32 (backward, pixels),
    ``depth`` L×1×H×W float32 metres (0 = invalid), ``valid`` L×1×H×W bool (depth > 0),
    ``prev_frame`` 3×H×W, ``has_prev`` bool, ``frame_ids`` L int64, ``key`` str.
    ``crop`` is (width, height), ``None`` keeps the full frames. ``flow`` is anything with
    ``flow(sequence, frame)``: a ``flowgru.flow.cache.FlowProvider`` with a computing backend,
    or ``FlowProvider(root, get_backend("file"))`` for the ground-truth flow of synthetic drives.
    """

    def __init__(
        self,
        sequences: Seq[Sequence],
        flow: FlowSource,
        rows: Seq[tuple[str, int]] | None = None,
        *,
        length: int = 20,
        chunk: int = 50,
        offset: int = 5,
        crop: tuple[int, int] | None = (960, 320),
        seed: int = 0,
        epoch: int = 0,
    ) -> None:
        if length < 1 or chunk < 1 or offset < 0:
            raise ConfigError(f"bad clip settings length={length} chunk={chunk} offset={offset}")
        self.sequences = {s.key: s for s in sequences}
        self.rows = list(rows) if rows is not None else default_rows(sequences, chunk, offset)
        self.flow_source = flow
        self.length, self.chunk, self.offset = length, chunk, offset
        self.crop = crop
        self.seed, self.epoch = seed, epoch
        for key, _ in self.rows:
            if key not in self.sequences:
                raise DataError(f"training row names sequence {key!r}, which is not in the data")
        for key in {k for k, _ in self.rows}:
            s = self.sequences[key]
            if len(s) < length:
                raise DataError(f"{key}: {len(s)} frames, fewer than the clip length {length}")
            if crop is not None and (crop[0] > s.width or crop[1] > s.height):
                raise ConfigError(
                    f"crop {crop[0]}x{crop[1]} is larger than the frames of {key} "
                    f"({s.width}x{s.height})"
                )

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.rows)

    def spec(self, index: int) -> ClipSpec:
        """The frames and crop of sample ``index`` for the current seed and epoch."""
        key, chunk = self.rows[index]
        s = self.sequences[key]
        rng = np.random.default_rng([self.seed, self.epoch, index])
        n = len(s)
        start = self.offset + chunk * self.chunk + int(rng.integers(self.chunk))
        hi = n - self.offset - self.length
        if hi < 0:
            hi = n - self.length
        start = int(np.clip(start, min(self.offset, hi), hi))
        if self.crop is None:
            box = (0, 0, s.width, s.height)
        else:
            cw, ch = self.crop
            box = (
                int(rng.integers(s.width - cw + 1)),
                int(rng.integers(s.height - ch + 1)),
                cw,
                ch,
            )
        return ClipSpec(key, s.frames[start : start + self.length], box)

    def __getitem__(self, index: int) -> dict[str, Any]:
        spec = self.spec(index)
        s = self.sequences[spec.key]
        x, y, w, h = spec.crop

        def cut(a: np.ndarray) -> np.ndarray:
            return a[y : y + h, x : x + w]

        frames = np.stack([cut(s.read_image(f)) for f in spec.frames])
        flows = np.stack([cut(self.flow_source.flow(s, f)) for f in spec.frames])
        depth = np.stack([_gt_or_zeros(s, f, cut) for f in spec.frames])
        prev = s.previous(spec.frames[0])
        prev_frame = cut(s.read_image(prev)) if prev is not None else frames[0]
        depth_t = torch.from_numpy(depth)[:, None]
        return {
            "frames": torch.from_numpy(frames).permute(0, 3, 1, 2).float().div_(255.0),
            "flows": torch.from_numpy(np.ascontiguousarray(flows)).permute(0, 3, 1, 2).float(),
            "depth": depth_t,
            "valid": depth_t > 0,
            "prev_frame": torch.from_numpy(prev_frame.copy()).permute(2, 0, 1).float() / 255.0,
            "has_prev": prev is not None,
            "frame_ids": torch.tensor(spec.frames, dtype=torch.int64),
            "key": spec.key,
        }


def _gt_or_zeros(s: Sequence, frame: int, cut) -> np.ndarray:
    gt = s.ground_truth(frame)
    if gt is None:
        return np.ascontiguousarray(cut(np.zeros(s.size, np.float32)))
    return np.ascontiguousarray(cut(gt), dtype=np.float32)


def cityscapes_clips(
    sequences: Seq[Sequence],
    flow: FlowSource,
    *,
    length: int = 5,
    snippet: int = 30,
    crop: tuple[int, int] | None = (960, 320),
    seed: int = 0,
    epoch: int = 0,
) -> ClipDataset:
    """Cityscapes pre-training clips: one row per snippet, ``length`` frames, no offset."""
    rows = [(s.key, 0) for s in sequences]
    return ClipDataset(
        sequences,
        flow,
        rows,
        length=length,
        chunk=snippet,
        offset=0,
        crop=crop,
        seed=seed,
        epoch=epoch,
    )


def resize_for_model(
    frame: np.ndarray, flow: np.ndarray | None, height: int = 320, width: int = 960
) -> tuple[np.ndarray, np.ndarray | None]:
    """Area-resize an H×W×C frame (any dtype) and its H×W×2 flow to the model size with
    OpenCV's ``INTER_AREA``, rescaling the flow vectors: u × ``width / W``, v × ``height / H``.
    Returns (frame, flow)."""
    h, w = frame.shape[:2]
    out = cv2.resize(np.asarray(frame), (width, height), interpolation=cv2.INTER_AREA)
    if flow is None:
        return out, None
    f = cv2.resize(np.asarray(flow, np.float32), (width, height), interpolation=cv2.INTER_AREA)
    f = f * np.array([width / w, height / h], np.float32)
    return out, f.astype(np.float32)


def resize_prediction(depth: np.ndarray, height: int, width: int) -> np.ndarray:
    """Resize an H×W predicted depth map back to the frame size (bilinear, half-pixel
    centres, values kept)."""
    return cv2.resize(
        np.asarray(depth, np.float32), (width, height), interpolation=cv2.INTER_LINEAR
    )
