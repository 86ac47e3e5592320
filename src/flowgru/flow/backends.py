"""Optical-flow backends. CONTRACT: ``get_backend(name, **params) -> FlowBackend``.

Every backend is called as ``backend(prev_rgb, rgb)`` with two H×W×3 uint8 RGB frames and
returns the H×W×2 float32 *backward* flow: a field on the current frame pointing into the
previous one, so that ``rgb(p) ≈ prev_rgb(p + flow(p))`` (OpenCV flow computed from the
current frame to the previous one). ``.name`` and ``.params`` identify the result for caches.

* ``dis`` — OpenCV DIS, ``preset`` ultrafast | fast | medium (default medium, as the authors).
* ``farneback`` — OpenCV Farnebäck with the usual parameters (overridable).
* ``file`` — reads ``.flo`` files instead of computing: from ``folder`` laid out like the
  predictions (``folder/<sequence.relative_path(frame, ".flo")>``), or, without ``folder``,
  from the sequence's ground-truth flow (synthetic ``DRIVE/flow_gt/image_0X``). It needs to
  know the frame, so it is used through ``frame_flow`` (``FlowProvider`` does this).
"""

from __future__ import annotations

import functools
import hashlib
import os
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from flowgru.data.sequence import Sequence
from flowgru.errors import ConfigError, DataError
from flowgru.io.flo import read_flo

DIS_PRESETS = {
    "ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
    "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
    "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
}
DIS_MIN_SIZE = 12  # pixels on each side; smaller frames make OpenCV's DIS fail or crash
# OpenCV's DIS also crashes (a segfault, or an assertion in resize) on frames under 32 rows
# that are more than twice as wide as high (100x12, 96x28; all three presets): its pyramid
# takes its depth from the width. Measured over heights 12-128 and widths 12-16384.
DIS_THIN_HEIGHT = 32
FARNEBACK_DEFAULTS: dict[str, Any] = {
    "pyr_scale": 0.5,
    "levels": 5,
    "winsize": 15,
    "iterations": 3,
    "poly_n": 5,
    "poly_sigma": 1.2,
}


def _gray(rgb: np.ndarray, what: str) -> np.ndarray:
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise DataError(f"{what} must be H×W×3 uint8 RGB, got {rgb.dtype} {rgb.shape}")
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)


class FlowBackend:
    """Base class: ``name``, ``params`` and ``__call__(prev_rgb, rgb) -> H×W×2 float32``."""

    name: str = ""
    needs_images: bool = True

    def __init__(self, **params: Any) -> None:
        self.params: dict[str, Any] = dict(params)

    def __call__(self, prev_rgb: np.ndarray, rgb: np.ndarray) -> np.ndarray:
        prev, cur = _gray(prev_rgb, "prev_rgb"), _gray(rgb, "rgb")
        if prev.shape != cur.shape:
            raise DataError(f"frames differ in size: {prev.shape} and {cur.shape}")
        return np.ascontiguousarray(self._compute(prev, cur), dtype=np.float32)

    def _compute(self, prev_gray: np.ndarray, gray: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def frame_flow(
        self, sequence: Sequence, frame: int, prev_rgb: np.ndarray | None, rgb: np.ndarray | None
    ) -> np.ndarray:
        """Flow of ``frame`` of ``sequence`` (into the previous frame) from the two images."""
        if prev_rgb is None or rgb is None:
            raise DataError(f"backend {self.name} needs both frames")
        try:
            return self(prev_rgb, rgb)
        except DataError as exc:  # say which frame
            raise DataError(f"{sequence.image_path(frame)}: {exc}") from None

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.params})"


def check_dis_size(
    height: int, width: int, what: str = "frames", *, other_flow: bool = True
) -> None:
    """DataError when frames are smaller than DIS accepts: ``DIS_MIN_SIZE`` on each side, and
    under ``DIS_THIN_HEIGHT`` rows at most twice as wide as high (OpenCV crashes otherwise).
    ``other_flow``: the command can use another flow (its advice names farneback)."""
    instead = " or the farneback flow" if other_flow else " (this command's flow is DIS)"
    if min(height, width) < DIS_MIN_SIZE:
        raise DataError(
            f"{what} of {width}x{height} are smaller than the {DIS_MIN_SIZE}x{DIS_MIN_SIZE} "
            f"that DIS flow accepts; use larger frames{instead}"
        )
    if height < DIS_THIN_HEIGHT and width > 2 * height:
        raise DataError(
            f"{what} of {width}x{height} are too thin for DIS flow (under {DIS_THIN_HEIGHT} "
            "rows it takes frames at most twice as wide as high; OpenCV crashes on others); "
            f"use taller frames{instead}"
        )


class DISBackend(FlowBackend):
    name = "dis"

    def __init__(self, preset: str = "medium") -> None:
        if preset not in DIS_PRESETS:
            raise ConfigError(f"DIS preset must be one of {sorted(DIS_PRESETS)}, got {preset!r}")
        super().__init__(preset=preset)
        self._dis: Any = None

    def _compute(self, prev_gray: np.ndarray, gray: np.ndarray) -> np.ndarray:
        check_dis_size(*gray.shape[:2])  # OpenCV fails, or crashes the process, below that
        if self._dis is None:
            self._dis = cv2.DISOpticalFlow_create(DIS_PRESETS[self.params["preset"]])
        # calc(I0, I1) gives f with I0(p) ≈ I1(p + f(p)): current → previous is backward flow.
        return self._dis.calc(gray, prev_gray, None)

    def __getstate__(self) -> dict[str, Any]:
        return {"params": self.params, "_dis": None}


class FarnebackBackend(FlowBackend):
    name = "farneback"

    def __init__(self, **params: Any) -> None:
        unknown = set(params) - set(FARNEBACK_DEFAULTS)
        if unknown:
            raise ConfigError(
                f"unknown Farneback parameters {sorted(unknown)}; "
                f"known: {sorted(FARNEBACK_DEFAULTS)}"
            )
        super().__init__(**{**FARNEBACK_DEFAULTS, **params})

    def _compute(self, prev_gray: np.ndarray, gray: np.ndarray) -> np.ndarray:
        p = self.params
        return cv2.calcOpticalFlowFarneback(
            gray,
            prev_gray,
            None,
            p["pyr_scale"],
            p["levels"],
            p["winsize"],
            p["iterations"],
            p["poly_n"],
            p["poly_sigma"],
            0,
        )


class FileBackend(FlowBackend):
    """Reads precomputed ``.flo`` files (see the module docstring)."""

    name = "file"
    needs_images = False

    def __init__(self, folder: str | os.PathLike | None = None) -> None:
        super().__init__(folder=None if folder is None else str(folder))

    def path(self, sequence: Sequence, frame: int) -> Path:
        folder = self.params["folder"]
        if folder is not None:
            return Path(folder) / sequence.relative_path(frame, ".flo")
        path = sequence.flow_gt_path(frame)
        if path is None:
            raise DataError(
                f"{sequence.key}: no flow_gt folder (ground-truth flow: synthetic drives only); "
                "give a folder of .flo files or another flow (--tdt-flow dis)"
            )
        return path

    def __call__(self, prev_rgb: np.ndarray, rgb: np.ndarray) -> np.ndarray:
        raise ConfigError("the file flow backend reads per frame: use frame_flow or FlowProvider")

    def frame_flow(
        self, sequence: Sequence, frame: int, prev_rgb: np.ndarray | None, rgb: np.ndarray | None
    ) -> np.ndarray:
        path = self.path(sequence, frame)
        flow = read_flo(path)  # NaN or inf values are a DataError naming the file
        _check_record(path, sequence, frame)
        if flow.shape[:2] != sequence.size:
            raise DataError(
                f"{path}: flow is {flow.shape[1]}x{flow.shape[0]}, frames of {sequence.key} are "
                f"{sequence.width}x{sequence.height}"
            )
        return flow


def _check_record(path: Path, sequence: Sequence, frame: int) -> None:
    """A ``.flo`` of flowgru's flow cache carries a record beside it (``NNNNNNNNNN.flo.json``,
    :mod:`flowgru.flow.cache`) with the SHA-256 of the two frame files it was computed from:
    where one is there and names other frames than ``sequence``'s (a cache of another drive
    copied under this one's name), the flow is not this frame's: a DataError naming it. Flows
    without a record (ground truth, other tools) are read as they are."""
    import json

    try:
        record = json.loads(path.with_name(path.name + ".json").read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        return
    prev = sequence.previous(frame)
    if not isinstance(record, dict) or prev is None:
        return
    for key, number in (("frame_sha256", frame), ("prev_sha256", prev)):
        expected = record.get(key)
        image = sequence.image_path(number)
        if isinstance(expected, str) and _image_digest(image) != expected:
            raise DataError(
                f"{path}: this flow was computed from other frames than {image} (its record "
                f"{path.name}.json gives another SHA-256): not the flow of {sequence.key} "
                f"frame {frame}"
            )


def _image_digest(path: Path) -> str:
    """SHA-256 of a frame file; the last few kept by path, size and mtime, since consecutive
    flows share a frame (each would otherwise be hashed twice)."""
    st = path.stat()
    return _digest_of(str(path), st.st_size, st.st_mtime_ns)


@functools.lru_cache(maxsize=4)
def _digest_of(path: str, size: int, mtime_ns: int) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


_BACKENDS: dict[str, type[FlowBackend]] = {
    "dis": DISBackend,
    "farneback": FarnebackBackend,
    "file": FileBackend,
}


def get_backend(name: str, **params: Any) -> FlowBackend:
    """A flow backend by name (``dis``, ``farneback``, ``file``) with its parameters."""
    if name not in _BACKENDS:
        raise ConfigError(f"unknown flow method {name!r}; choose one of {sorted(_BACKENDS)}")
    try:
        return _BACKENDS[name](**params)
    except TypeError as exc:
        raise ConfigError(f"flow method {name!r}: bad parameters {params} ({exc})") from None


def with_backward_flow(
    frames: Iterable[np.ndarray], backend: FlowBackend
) -> Iterator[tuple[np.ndarray, np.ndarray | None]]:
    """Each of ``frames`` (H×W×3 uint8 RGB, in order) with its backward flow into the frame
    before (H×W×2 float32 pixels; ``None`` for the first): the frame → flow iteration of every
    loop that feeds a model outside the streaming engine (int8 and ONNX calibration)."""
    prev = None
    for rgb in frames:
        yield rgb, (None if prev is None else backend(prev, rgb))
        prev = rgb
