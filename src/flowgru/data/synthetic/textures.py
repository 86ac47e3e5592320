"""Procedural textures, evaluated analytically at ray hit points.

Every texture is a function of a primitive's *local* surface coordinates, so it moves with the
primitive and the same surface point has the same colour in every frame (the property the flow
ground truth and the photometric warp test rely on). Aliasing is controlled like a mip-map:
each noise octave fades out where its wavelength falls below ~4 pixel footprints (``fp``, the
size in metres of one pixel on the surface), and sharp edges (lane markings, window frames)
are box-filtered over one footprint.
"""

from __future__ import annotations

import numpy as np

F32 = np.float32


def _mix_seed(seed: int | np.ndarray) -> np.ndarray:
    """A seed (int, or per-point int array: one seed per primitive) spread over 32 bits."""
    return (np.asarray(seed, np.int64) * 0x9E3779B1 & 0xFFFFFFFF).astype(np.uint32)


_HX, _HY = np.uint32(0x8DA6B343), np.uint32(0xD8163841)


def _finish(h: np.ndarray) -> np.ndarray:
    """Scramble a uint32 lattice key (xor-shift-multiply) → float32 in [0, 1)."""
    h ^= h >> np.uint32(15)
    h *= np.uint32(0x2C1B3C6D)
    h ^= h >> np.uint32(13)
    return (h >> np.uint32(8)).astype(F32) * F32(1.0 / 16777216.0)


def _hash(ix: np.ndarray, iy: np.ndarray, smix: np.ndarray) -> np.ndarray:
    """Integer lattice hash → float32 in [0, 1) (multiply, xor-shift rounds, wrapping).

    ``smix`` is a seed from ``_mix_seed`` (a scalar or one per point).
    """
    return _finish((ix.view(np.uint32) * _HX) ^ (iy.view(np.uint32) * _HY) ^ smix)


def cell_hash(x: np.ndarray, y: np.ndarray, seed: int) -> np.ndarray:
    """A random value in [0, 1) constant over each unit cell of (x, y)."""
    return _hash(np.floor(x).astype(np.int32), np.floor(y).astype(np.int32), _mix_seed(seed))


def value_noise(x: np.ndarray, y: np.ndarray, seed: int) -> np.ndarray:
    """Smooth 2-D value noise in [0, 1): hashed lattice values, smoothstep-interpolated."""
    fx = np.floor(x)
    fy = np.floor(y)
    tx = x - fx
    ty = y - fy
    sx = tx * tx * (F32(3) - F32(2) * tx)
    sy = ty * ty * (F32(3) - F32(2) * ty)
    # keys of the four lattice corners share their row and column products
    kx0 = fx.astype(np.int32).view(np.uint32) * _HX
    kx1 = kx0 + _HX
    ky0 = fy.astype(np.int32).view(np.uint32) * _HY
    ky0 ^= _mix_seed(seed)
    ky1 = (fy.astype(np.int32).view(np.uint32) + np.uint32(1)) * _HY
    ky1 ^= _mix_seed(seed)
    a = _finish(kx0 ^ ky0)
    b = _finish(kx1 ^ ky0)
    c = _finish(kx0 ^ ky1)
    d = _finish(kx1 ^ ky1)
    top = a + (b - a) * sx
    bottom = c + (d - c) * sx
    return top + (bottom - top) * sy


def fbm(
    x: np.ndarray,
    y: np.ndarray,
    fp: np.ndarray,
    seed: int,
    base_freq: float,
    octaves: int,
    gain: float = 0.55,
) -> np.ndarray:
    """Fractal noise in about [-1, 1], band-limited by the pixel footprint ``fp`` (metres).

    Octave k has frequency ``base_freq * 2**k`` (cycles per metre); its weight falls from 1 at
    4 pixels per cycle to 0 at 2 pixels per cycle, and octaves invisible everywhere are skipped.
    """
    out = np.zeros(np.shape(x), F32)
    amp = 1.0
    norm = 0.0
    fp_min = float(fp.min()) if fp.size else 0.0
    seed = np.asarray(seed, np.int64)
    for k in range(octaves):
        f = base_freq * 2.0**k
        if fp_min * f >= 0.5:
            break
        w = np.clip((F32(0.5) - fp * F32(f)) * F32(4.0), 0.0, 1.0)
        norm += amp
        live = np.flatnonzero(w > 0)
        if len(live) < 0.6 * len(w):  # fine octaves: only where they are visible
            sk = seed[live] if seed.ndim else seed
            n = value_noise(x[live] * F32(f), y[live] * F32(f), sk + 101 * k)
            out[live] += F32(amp) * w[live] * (n - F32(0.5)) * F32(2.0)
        else:
            n = value_noise(x * F32(f), y * F32(f), seed + 101 * k)
            out += F32(amp) * w * (n - F32(0.5)) * F32(2.0)
        amp *= gain
    return out / F32(max(norm, 1e-6))


def band(x: np.ndarray, lo, hi, fp: np.ndarray) -> np.ndarray:
    """Box-filtered indicator of ``lo <= x <= hi`` (1 inside, 0 outside, linear over ``fp``).

    ``lo`` and ``hi`` are numbers or per-point arrays.
    """
    w = np.maximum(fp, F32(1e-4))
    lo, hi = np.asarray(lo, F32), np.asarray(hi, F32)
    return np.clip((x - lo) / w + F32(0.5), 0, 1) * np.clip((hi - x) / w + F32(0.5), 0, 1)


def mix(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Per-pixel blend of colours ``a`` and ``b`` (n×3 or 3) by weights ``t`` (n)."""
    return a + (b - a) * t[:, None]


def ground(s: np.ndarray, d: np.ndarray, fp: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Street surface at street coordinates (s along the road, d to the left of its centre).

    ``p`` = [road half-width, sidewalk width, lane count, seed, ...]. Asphalt with patches and
    grain, dashed lane lines and solid edge lines, a curb, paved sidewalks, then grass.
    """
    half, walk, lanes, seed = float(p[0]), float(p[1]), int(p[2]), int(p[3])
    ad = np.abs(d)
    grain = fbm(s, d, fp, seed, 0.35, 7)
    col = np.empty(s.shape + (3,), F32)
    # asphalt: grey with large darker repair patches and fine grain
    patch = np.clip(fbm(s * F32(0.3), d * F32(0.6), fp, seed + 7, 0.2, 2) * 3, -1, 1)
    g = F32(0.33) + F32(0.11) * grain + F32(0.04) * patch
    col[:] = g[:, None] * np.array([1.0, 1.0, 1.03], F32)
    # lane boundaries (dashed 3 m of every 9 m) and solid edge lines (before the parking strip)
    lane_w = 3.5
    paint = np.zeros_like(s)
    dash = band(np.mod(s, F32(9.0)), 0.0, 3.0, fp)
    for k in range(1, lanes):
        y = -lanes * lane_w / 2 + k * lane_w
        line = band(d, y - 0.07, y + 0.07, fp)
        paint = np.maximum(paint, line * (1 if abs(y) < 1e-3 and lanes > 2 else dash))
    edge = lanes * lane_w / 2
    paint = np.maximum(paint, band(ad, edge, edge + 0.15, fp))
    paint *= F32(0.85) + F32(0.15) * grain
    col = mix(col, np.array([0.86, 0.86, 0.82], F32), paint)
    # curb stones, then a paved sidewalk (0.5 m slabs, each slab its own shade, grout lines)
    curb = band(ad, half, half + 0.3, fp)
    slab = cell_hash(s * F32(2.0), ad * F32(2.0), seed + 3)
    grout = band(np.mod(s, F32(0.5)), 0.02, 0.48, fp) * band(np.mod(ad, F32(0.5)), 0.02, 0.48, fp)
    pave = (F32(0.50) + F32(0.12) * slab + F32(0.05) * grain) * (F32(0.75) + F32(0.25) * grout)
    walk_w = band(ad, half + 0.3, half + walk, fp)
    col = mix(col, np.array([0.62, 0.61, 0.58], F32) * (F32(0.9) + F32(0.1) * grain[:, None]), curb)
    col = mix(col, pave[:, None] * np.array([1.0, 0.95, 0.9], F32), walk_w)
    # beyond the sidewalk: grass and dirt
    beyond = np.clip((ad - F32(half + walk)) / np.maximum(fp, F32(1e-4)) + F32(0.5), 0, 1)
    grass = np.array([0.25, 0.36, 0.15], F32) * (F32(0.8) + F32(0.35) * grain[:, None])
    return mix(col, grass, beyond)


def facade(u: np.ndarray, v: np.ndarray, fp: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Building wall at wall coordinates (u along the wall, v height above ground, metres).

    ``p`` (n×P, per point) = [wall rgb, window rgb, floor height, window spacing, seed].
    Storeys of windows (each pane a slightly different reflection) in a noisy brick wall.
    """
    wall, glass = p[:, 0:3], p[:, 3:6]
    floor_h, spacing, seed = p[:, 6], p[:, 7], p[:, 8].astype(np.int64)
    n = fbm(u, v, fp, seed, 0.5, 7)
    brick = band(np.mod(v, F32(0.25)), 0.02, 0.23, fp) * band(
        np.mod(u + F32(0.125) * np.floor(v / F32(0.25)), F32(0.5)), 0.02, 0.48, fp
    )
    shade = F32(0.85) + F32(0.2) * n + F32(0.08) * brick
    col = wall * shade[:, None]
    fv = np.mod(v, floor_h)
    fu = np.mod(u, spacing)
    win = band(fv, 0.9, floor_h - 0.6, fp) * band(fu, 0.45, spacing - 0.45, fp)
    win *= (v > floor_h * F32(0.8)).astype(F32)
    pane = cell_hash(u / spacing, v / floor_h, seed + 5)
    refl = F32(0.6) + F32(0.5) * pane + F32(0.25) * fbm(u * F32(0.5), v, fp, seed + 9, 0.6, 3)
    frame = F32(1.0) - band(np.mod(fu - spacing / 2, spacing), -0.04, 0.04, fp) * F32(0.5)
    gcol = glass * (refl * frame)[:, None]
    return mix(col, gcol, win)


def car_paint(u: np.ndarray, v: np.ndarray, fp: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Car body (u, v on a face): the paint colour with dirt, a dark bumper and door seams."""
    paint, seed = p[:, 0:3], p[:, 8].astype(np.int64)
    n = fbm(u, v, fp, seed, 1.0, 7)
    col = paint * (F32(0.85) + F32(0.3) * n)[:, None]
    seam = band(np.mod(u, F32(1.1)), 0.0, 0.04, fp) * F32(0.6)
    bumper = band(v, 0.0, 0.25, fp)
    col = mix(col, np.array([0.08, 0.08, 0.09], F32), np.maximum(seam, bumper))
    return col


def car_glass(u: np.ndarray, v: np.ndarray, fp: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Car cabin: dark tinted glass with streaky reflections between painted pillars."""
    paint, seed = p[:, 0:3], p[:, 8].astype(np.int64)
    streak = fbm(u * F32(3.0) + v, v * F32(0.5), fp, seed + 1, 1.0, 6)
    glass = np.array([0.12, 0.15, 0.2], F32)[None, :] * (F32(1.0) + F32(0.8) * streak)[:, None]
    pillar = F32(1.0) - band(np.mod(u, F32(1.2)), 0.12, 1.08, fp)
    return mix(glass, paint, pillar)


def bark(u: np.ndarray, v: np.ndarray, fp: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Trunks and poles: vertical streaks (bark) or a painted metal band pattern (poles)."""
    base, seed = p[:, 0:3], p[:, 8].astype(np.int64)
    n = fbm(u * F32(4.0), v * F32(0.7), fp, seed, 2.0, 6)
    rings = band(np.mod(v, F32(1.5)), 0.0, 0.1, fp) * p[:, 3]
    return base * (F32(0.8) + F32(0.35) * n - F32(0.3) * rings)[:, None]


def foliage(q: np.ndarray, fp: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Tree crowns: clumpy green noise on the local 3-D point ``q`` (3×n) of a sphere."""
    base, seed = p[:, 0:3], p[:, 8].astype(np.int64)
    a = fbm(q[0] + F32(0.7) * q[2], q[1] - F32(0.4) * q[2], fp, seed, 1.5, 7)
    b = fbm(q[1] + F32(0.3) * q[0], q[2], fp, seed + 2, 1.5, 7)
    return base * (F32(0.8) + F32(0.45) * (a + b) / 2)[:, None]


def sky(dirs: np.ndarray) -> np.ndarray:
    """Sky colour from world ray directions only (3×n, z up): gradient and clouds at infinity."""
    d = dirs / np.sqrt((dirs * dirs).sum(0))
    up = np.clip(d[2], -0.2, 1.0)
    horizon = np.array([0.78, 0.84, 0.9], F32)
    zenith = np.array([0.35, 0.55, 0.85], F32)
    col = mix(horizon, zenith, np.sqrt(np.clip(up, 0, 1)))
    # clouds on a plane "at infinity": coordinates from the direction alone
    h = np.maximum(up, F32(0.03))
    cx = d[0] / h
    cy = d[1] / h
    fp = np.full(cx.shape, F32(0.004)) / (h * h)
    c = np.clip(fbm(cx, cy, fp, 17, 0.8, 6) * F32(1.6) + F32(0.1), 0, 1)
    return mix(col, np.array([0.95, 0.95, 0.96], F32), c * np.clip(up * F32(8), 0, 1))
