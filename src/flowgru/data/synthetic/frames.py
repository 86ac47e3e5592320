"""Synthetic frames made in memory, for benchmarks, tests and calibration.

* :func:`synthetic_frames`: a camera panning over a random texture (cheap, any size);
* :func:`synthetic_drive_frames`: a street drive of ``flowgru synth``'s renderer.
"""

from __future__ import annotations

from collections.abc import Iterator

import cv2
import numpy as np

from flowgru.data.synthetic import render
from flowgru.data.synthetic.scene import build_scene


def synthetic_frames(
    count: int, width: int, height: int, seed: int = 0, speed: float = 2.0
) -> Iterator[np.ndarray]:
    """A camera panning over a random texture: ``count`` H×W×3 uint8 frames, made on the fly.

    For benchmarks and tests: deterministic, constant memory (one texture, one frame at a time).
    """
    rng = np.random.default_rng(seed)
    big_h, big_w = height + 64, width * 3
    noise = rng.random((big_h // 8 + 1, big_w // 8 + 1, 3), dtype=np.float32)
    texture = cv2.resize(noise, (big_w, big_h), interpolation=cv2.INTER_CUBIC)
    texture = (np.clip(texture, 0, 1) * 255).astype(np.uint8)
    span = big_w - width
    for i in range(count):
        pos = (i * speed) % (2 * span)
        x = int(pos if pos <= span else 2 * span - pos)
        y = int(16 + 8 * np.sin(i / 25.0))
        yield np.ascontiguousarray(texture[y : y + height, x : x + width])


def synthetic_drive_frames(seed: int, count: int, width: int, height: int) -> list[np.ndarray]:
    """``count`` H×W×3 uint8 frames of the synthetic street drive ``seed`` (``flowgru synth``'s
    renderer, in memory)."""
    cam = render.PinholeGrid(render.Intrinsics.kitti(width, height))
    scene = build_scene(seed, count)
    return [
        np.ascontiguousarray(render.shade(scene, cam, render.cast_camera(scene, cam, f)))
        for f in range(count)
    ]
