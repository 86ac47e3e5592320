"""Scenery placement: primitives for buildings, poles, trees and cars along the street.

Every object is placed in street coordinates (s, d) and turned to the street's heading there;
a car is a body box, a cabin box and four wheel boxes on its own frame (x forward, z up), so
one pose moves all its parts. Texture parameters go in each primitive's ``params`` row.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from flowgru.data.synthetic.raycast import BOX, CYLINDER, SPHERE, Primitives
from flowgru.data.synthetic.street import Street

GROUND, FACADE, CAR, GLASS, BARK, FOLIAGE = range(6)
N_PARAMS = 10
LANE = 3.5
BLOCK = 40.0


def yaw_matrix(psi: np.ndarray | float) -> np.ndarray:
    """Rotation(s) about world z by ``psi`` (…×3×3)."""
    c, s = np.cos(psi), np.sin(psi)
    z, o = np.zeros_like(c), np.ones_like(c)
    return np.stack(
        [np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2
    )


@dataclass
class Builder:
    """Collects primitives as lists before packing them into ``Primitives``."""

    rows: list[tuple] = field(default_factory=list)

    def add(self, kind, size, material, params, parent=-1, R=None, t=(0, 0, 0)) -> None:
        p = np.zeros(N_PARAMS)
        p[: len(params)] = params
        self.rows.append(
            (
                kind,
                np.asarray(size, float),
                material,
                p,
                parent,
                np.eye(3) if R is None else R,
                np.asarray(t, float),
            )
        )

    def pack(self) -> Primitives:
        cols = list(zip(*self.rows, strict=True))
        return Primitives(
            kind=np.array(cols[0], np.int32),
            size=np.array(cols[1]),
            material=np.array(cols[2], np.int32),
            params=np.array(cols[3]),
            parent=np.array(cols[4], np.int32),
            offset_R=np.array(cols[5]),
            offset_t=np.array(cols[6]),
        )


def add_car(b: Builder, rng: np.random.Generator, parent: int, R=None, t=(0.0, 0.0, 0.0)) -> None:
    """A car: body box, cabin box and four wheels, on a body frame (x forward, z up)."""
    R0 = np.eye(3) if R is None else R
    t0 = np.asarray(t, float)
    length, width, hb = rng.uniform(3.8, 4.9), rng.uniform(1.7, 1.95), rng.uniform(0.7, 0.95)
    paint = rng.choice(
        [
            [0.7, 0.1, 0.1],
            [0.1, 0.2, 0.6],
            [0.85, 0.85, 0.85],
            [0.15, 0.15, 0.15],
            [0.6, 0.6, 0.62],
            [0.1, 0.4, 0.2],
            [0.8, 0.6, 0.1],
        ]
    )
    paint = np.clip(np.asarray(paint) * rng.uniform(0.85, 1.15), 0, 1)
    seed = rng.integers(1 << 20)
    parts = [
        ((length / 2, width / 2, hb / 2), CAR, (0, 0, 0.3 + hb / 2)),
        ((0.27 * length, width / 2 - 0.1, 0.27), GLASS, (-0.08 * length, 0, 0.57 + hb)),
    ]
    for sx in (-1, 1):
        for sy in (-1, 1):
            parts.append(
                ((0.33, 0.11, 0.33), CAR, (sx * 0.33 * length, sy * (width / 2 - 0.1), 0.33))
            )
    for i, (half, mat, off) in enumerate(parts):
        col = paint if i < 2 else np.array([0.05, 0.05, 0.05])
        b.add(
            BOX, half, mat, [*col, 0, 0, 0, 0, 0, seed + i], parent, R0, t0 + R0 @ np.asarray(off)
        )


def place(
    b: Builder,
    street: Street,
    s: float,
    d: float,
    kind,
    size,
    mat,
    params,
    z: float = 0.0,
    yaw: float = 0.0,
) -> None:
    xy, psi = street.place(s, d)
    b.add(kind, size, mat, params, -1, yaw_matrix(float(psi) + yaw), (xy[0], xy[1], z))


def add_block_side(
    b: Builder,
    rng: np.random.Generator,
    street: Street,
    s0: float,
    side: int,
    half: float,
    walk: float,
) -> None:
    """Buildings, poles, trees and parked cars along one side of one block (drawn from
    ``rng`` in that order)."""
    _add_buildings(b, rng, street, s0, side, half, walk)
    _add_poles(b, rng, street, s0, side, half)
    _add_trees(b, rng, street, s0, side, half, walk)
    _add_parked_cars(b, rng, street, s0, side, half)


def _add_buildings(b, rng, street, s0: float, side: int, half: float, walk: float) -> None:
    """Facade boxes with gaps, set back behind the sidewalk, to the end of the block."""
    s = s0
    while s < s0 + BLOCK - 4:
        w = min(rng.uniform(8, 22), s0 + BLOCK - s)
        if rng.random() < 0.2:
            s += rng.uniform(3, 10)  # a gap between buildings
            continue
        depth, height, back = 12.0, rng.uniform(5, 28), rng.uniform(0, 5)
        wall = rng.uniform(0.3, 0.85, 3) * rng.uniform(0.7, 1.0)
        glass = np.array([0.25, 0.32, 0.4]) * rng.uniform(0.6, 1.2)
        params = [
            *wall,
            *glass,
            rng.uniform(2.9, 3.6),
            rng.uniform(1.8, 3.2),
            rng.integers(1 << 20),
        ]
        d = side * (half + walk + back + depth / 2)
        place(
            b,
            street,
            s + w / 2,
            d,
            BOX,
            (w / 2, depth / 2, height / 2),
            FACADE,
            params,
            z=height / 2,
        )
        s += w


def _add_poles(b, rng, street, s0: float, side: int, half: float) -> None:
    """Up to two poles at the curb."""
    for _ in range(rng.integers(0, 3)):
        h, r = rng.uniform(5, 8), rng.uniform(0.08, 0.15)
        col = rng.uniform(0.3, 0.7) * np.ones(3)
        place(
            b,
            street,
            s0 + rng.uniform(0, BLOCK),
            side * (half + 0.6),
            CYLINDER,
            (r, r, h),
            BARK,
            [*col, 1.0, 0, 0, 0, 0, rng.integers(1 << 20)],
        )


def _add_trees(b, rng, street, s0: float, side: int, half: float, walk: float) -> None:
    """Up to two trees (a trunk and a crown) on the sidewalk."""
    for _ in range(rng.integers(0, 3)):
        st, h = s0 + rng.uniform(0, BLOCK), rng.uniform(2.5, 3.6)
        r, crown = rng.uniform(0.15, 0.25), rng.uniform(1.3, 2.4)
        d = side * (half + walk - 0.9)
        place(
            b,
            street,
            st,
            d,
            CYLINDER,
            (r, r, h),
            BARK,
            [0.35, 0.25, 0.15, 0, 0, 0, 0, 0, rng.integers(1 << 20)],
        )
        green = np.array([0.2, 0.4, 0.12]) * rng.uniform(0.7, 1.3, 3)
        place(
            b,
            street,
            st,
            d,
            SPHERE,
            (crown,) * 3,
            FOLIAGE,
            [*green, 0, 0, 0, 0, 0, rng.integers(1 << 20)],
            z=h + 0.6 * crown,
        )


def _add_parked_cars(b, rng, street, s0: float, side: int, half: float) -> None:
    """Cars in the parking strip, one slot every 6.5 m, each taken with probability 0.55."""
    for k in range(int(BLOCK // 6.5)):
        if rng.random() < 0.45:
            continue
        st = s0 + 6.5 * (k + 0.5) + rng.uniform(-0.6, 0.6)
        xy, psi = street.place(st, side * (half - 1.15))
        yaw = float(psi) + rng.uniform(-0.05, 0.05) + (np.pi if rng.random() < 0.3 else 0.0)
        add_car(b, rng, -1, yaw_matrix(yaw), (xy[0], xy[1], 0.0))
