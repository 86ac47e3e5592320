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

FLO_MAGIC = np.float32(202021.25)


def read_flo(path: str | os.PathLike) -> np.ndarray:
    """Read a ``.flo`` file as an H×W×2 float32 array; a clear DataError if it is malformed."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise DataError(f"{path}: flow file not found") from None
    if len(data) < 12:
        raise DataError(f"{path}: too short for a .flo header ({len(data)} bytes)")
    magic = np.frombuffer(data, dtype="<f4", count=1)[0]
    if magic != FLO_MAGIC:
        raise DataError(f"{path}: wrong .flo magic number {magic!r} (expected 202021.25)")
    width, height = (int(v) for v in np.frombuffer(data, dtype="<i4", count=2, offset=4))
    if width <= 0 or height <= 0 or width > 100_000 or height > 100_000:
        raise DataError(f"{path}: implausible .flo size {width}x{height}")
    expected = 12 + width * height * 2 * 4
    if len(data) != expected:
        raise DataError(
            f"{path}: .flo of {width}x{height} needs {expected} bytes, file has {len(data)}"
        )
    flow = np.frombuffer(data, dtype="<f4", offset=12).reshape(height, width, 2)
    return flow.astype(np.float32, copy=True)


def encode_flo(flow: np.ndarray) -> bytes:
    flow = np.asarray(flow)
    if flow.ndim != 3 or flow.shape[2] != 2:
        raise ValueError(f"flow must be H×W×2, got shape {flow.shape}")
    h, w = flow.shape[:2]
    header = np.array([FLO_MAGIC], "<f4").tobytes() + np.array([w, h], "<i4").tobytes()
    return header + np.ascontiguousarray(flow, dtype="<f4").tobytes()


def write_flo(path: str | os.PathLike, flow: np.ndarray) -> None:
    """Write an H×W×2 flow atomically as a ``.flo`` file."""
    write_bytes(path, encode_flo(flow))
