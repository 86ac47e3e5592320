"""Middlebury ``.flo`` files: magic float 202021.25, int32 width, int32 height, then H×W×2 float32.

A file ``NNNNNNNNNN.flo`` holds the *backward* flow of frame N (a field on frame N pointing into
frame N−1), in pixels.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from flowgru.atomic import write_bytes
from flowgru.errors import DataError
from flowgru.io.reading import read_input_bytes

FLO_MAGIC = np.float32(202021.25)


def read_flo(path: str | os.PathLike, finite: bool = True) -> np.ndarray:
    """Read a ``.flo`` file as an H×W×2 float32 array; a clear DataError if it is malformed
    or (``finite``) holds NaN or infinite values."""
    path = Path(path)
    data = read_input_bytes(path, "flow file")
    if len(data) < 12:
        raise DataError(f"{path}: too short for a .flo header ({len(data)} bytes)")
    magic = np.frombuffer(data, dtype="<f4", count=1)[0]
    if magic != FLO_MAGIC:
        raise DataError(f"{path}: wrong .flo magic number {float(magic)!r} (expected 202021.25)")
    width, height = (int(v) for v in np.frombuffer(data, dtype="<i4", count=2, offset=4))
    if width <= 0 or height <= 0 or width > 100_000 or height > 100_000:
        raise DataError(f"{path}: implausible .flo size {width}x{height}")
    expected = 12 + width * height * 2 * 4
    if len(data) != expected:
        raise DataError(
            f"{path}: .flo of {width}x{height} needs {expected} bytes, file has {len(data)}"
        )
    flow = np.frombuffer(data, dtype="<f4", offset=12).reshape(height, width, 2)
    flow = flow.astype(np.float32, copy=True)
    if finite:
        check_finite(flow, path)
    return flow


def check_finite(flow: np.ndarray, path: str | os.PathLike) -> None:
    """DataError naming ``path`` when ``flow`` holds NaN or infinite values."""
    bad = ~np.isfinite(flow)
    if bad.any():
        y, x, _ = np.argwhere(bad)[0]
        raise DataError(
            f"{path}: flow holds {int(bad.any(axis=2).sum())} pixel(s) with NaN or infinite "
            f"values (first at x={x}, y={y})"
        )


def max_plausible_flow(height: int, width: int) -> float:
    """The largest flow component a frame of H×W can sensibly hold: twice its larger side."""
    return 2.0 * max(height, width)


def check_plausible(flow: np.ndarray, path: str | os.PathLike) -> None:
    """DataError when ``flow`` is not finite or a vector is far larger than the frame."""
    check_finite(flow, path)
    limit = max_plausible_flow(*flow.shape[:2])
    peak = float(np.abs(flow).max()) if flow.size else 0.0
    if peak > limit:
        raise DataError(
            f"{path}: flow of {peak:.3g} pixels is implausible for a "
            f"{flow.shape[1]}x{flow.shape[0]} frame (at most {limit:.0f})"
        )


def encode_flo(flow: np.ndarray) -> bytes:
    flow = np.asarray(flow)
    if flow.ndim != 3 or flow.shape[2] != 2:
        raise DataError(f"flow must be H×W×2, got shape {flow.shape}")
    h, w = flow.shape[:2]
    header = np.array([FLO_MAGIC], "<f4").tobytes() + np.array([w, h], "<i4").tobytes()
    return header + np.ascontiguousarray(flow, dtype="<f4").tobytes()


def write_flo(path: str | os.PathLike, flow: np.ndarray) -> None:
    """Write an H×W×2 flow atomically as a ``.flo`` file."""
    write_bytes(path, encode_flo(flow))
