"""Depth maps on disk: uint16 PNG, value = metres × 256, 0 = no depth (KITTI convention)."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from flowgru.atomic import write_bytes
from flowgru.errors import DataError
from flowgru.io.png_check import read_png_unchanged

DEPTH_SCALE = 256.0
MAX_DEPTH_PNG = 65535 / DEPTH_SCALE  # 255.996 m, the largest depth a PNG can hold
# past this a depth is written as 65535 with more than the half step of rounding (exact in
# float32: 255.998046875 m)
_BEYOND_PNG = 65535.5 / DEPTH_SCALE


def read_depth_png(path: str | os.PathLike) -> np.ndarray:
    """Read an H×W float32 depth map in metres (0 = invalid) from a uint16 PNG."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: depth map not found")
    raw = read_png_unchanged(path, "PNG")
    if raw.ndim != 2 or raw.dtype != np.uint16:
        raise DataError(
            f"{path}: expected a single-channel uint16 depth PNG (metres × 256), got "
            f"{raw.dtype} with shape {raw.shape}"
        )
    return raw.astype(np.float32) / DEPTH_SCALE


def pixels_beyond_png(depth: np.ndarray) -> int:
    """How many pixels of an H×W depth map (metres) lie beyond the 255.996 m a depth PNG
    holds: ``encode_depth_png`` writes them as 65535, the largest value."""
    return int(np.count_nonzero(np.asarray(depth) > _BEYOND_PNG))


def encode_depth_png(depth: np.ndarray) -> bytes:
    """Encode an H×W depth map in metres as uint16 PNG bytes, clipped to the PNG range
    (``write_depth_png`` counts what is clipped and refuses a map that is mostly beyond)."""
    depth = np.asarray(depth)
    if depth.dtype != np.float32:  # float32 stays: × 256 and the rounding are exact in it
        depth = depth.astype(np.float64)
    if depth.ndim != 2:
        raise DataError(f"depth map must be H×W, got shape {depth.shape}")
    if not np.isfinite(depth).all():
        raise NonFiniteDepth("depth map contains NaN or Inf")
    raw = np.clip(np.round(depth * depth.dtype.type(DEPTH_SCALE)), 0, 65535).astype(np.uint16)
    ok, buf = cv2.imencode(".png", raw)
    if not ok:
        raise DataError("could not encode depth PNG")
    return buf.tobytes()


class NonFiniteDepth(DataError):
    """A depth map to be written holds NaN or Inf (the writer names the file)."""


class DepthBeyondPng(DataError):
    """Most of a depth map to be written lies beyond what a depth PNG holds (not metres)."""


def write_depth_png(path: str | os.PathLike, depth: np.ndarray) -> int:
    """Write an H×W depth map in metres atomically as a uint16 PNG (metres × 256).

    Returns how many pixels lay beyond the 255.996 m a PNG holds and were written as 65535
    (a few far pixels, such as sky, are normal). A map with more than half of its pixels
    with depth (> 0) beyond that is no map in metres: DepthBeyondPng, nothing written."""
    try:
        data = encode_depth_png(depth)
    except NonFiniteDepth:
        bad = int((~np.isfinite(np.asarray(depth, np.float64))).sum())
        raise NonFiniteDepth(
            f"{path}: depth map to write holds NaN or Inf ({bad} pixel(s))"
        ) from None
    beyond = pixels_beyond_png(depth)
    if beyond:
        with_depth = int(np.count_nonzero(np.asarray(depth) > 0))
        if 2 * beyond > with_depth:
            raise DepthBeyondPng(
                f"{path}: {beyond:,} of the {with_depth:,} pixels with depth of the map to "
                f"write are beyond {MAX_DEPTH_PNG:.3f} m, the most a 16-bit depth PNG "
                f"(metres x {DEPTH_SCALE:g}) holds (largest {float(np.max(depth)):g}); "
                "is the depth in metres?"
            )
    write_bytes(path, data)
    return beyond
