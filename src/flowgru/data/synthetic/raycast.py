"""Primitives and one vectorised ray caster shared by the camera and the LiDAR.

Each primitive lives in its own local frame; its pose ``(R, c)`` at a frame maps local points
to world points (``X = R @ x + c``). Local shapes:

- ``PLANE``: the ground, ``z = 0``, seen from above (``+z`` normal); infinite.
- ``BOX``: ``|x| <= hx, |y| <= hy, |z| <= hz`` (``size`` holds the half extents).
- ``CYLINDER``: vertical, radius ``size[0]``, ``0 <= z <= size[2]``; the side only (caps are
  never seen from road height: poles and trunks are taller than the sensors, and crowns sit on
  the trunks' tops).
- ``SPHERE``: radius ``size[0]`` about the local origin.

All rays of one sensor share one origin, which makes the local-frame tests cheap: the origin
is one 3-vector and only the directions are arrays. ``cast`` loops over primitives (tens) and
vectorises over rays; each primitive is tested only on the rectangles of the ray grid that its
bounding box can reach (the sensor supplies that function), and a z-buffer keeps the nearest.
Directions need not be unit length: the returned ``t`` is the ray parameter, so a camera whose
directions have unit z gets depth along the optical axis directly.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

PLANE, BOX, CYLINDER, SPHERE = 0, 1, 2, 3
EPS = 1e-4
F32 = np.float32

# the 8 corners of the unit cube [-1, 1]^3 and its 12 edges (pairs of corner indices)
CUBE = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], np.float64)
EDGES = [(a, b) for a in range(8) for b in range(a + 1, 8) if np.abs(CUBE[a] - CUBE[b]).sum() == 2]

Rect = tuple[int, int, int, int]  # rows r0:r1, cols c0:c1 of a ray grid
RectFn = Callable[[np.ndarray], list[Rect]]  # world corners (8×3) -> rectangles to test


@dataclass
class Primitives:
    """A structure of arrays for K primitives (see module docstring for the shapes).

    ``parent[k]`` is -1 for static scenery (``offset_*`` is then the world pose) or the index of
    the moving body (car) the primitive is attached to (``offset_*`` is its pose on that body).
    ``material`` selects a texture in ``textures``; ``params`` (K×P) holds its parameters.
    """

    kind: np.ndarray
    size: np.ndarray
    material: np.ndarray
    params: np.ndarray
    parent: np.ndarray
    offset_R: np.ndarray
    offset_t: np.ndarray

    def __len__(self) -> int:
        return len(self.kind)

    def local_corners(self) -> np.ndarray:
        """K×8×3 corners of each primitive's local bounding box (planes: all zeros, unused)."""
        lo = np.zeros((len(self), 3))
        hi = np.zeros((len(self), 3))
        box = self.kind == BOX
        lo[box], hi[box] = -self.size[box], self.size[box]
        cyl = self.kind == CYLINDER
        r = self.size[cyl, 0]
        lo[cyl] = np.stack([-r, -r, np.zeros_like(r)], 1)
        hi[cyl] = np.stack([r, r, self.size[cyl, 2]], 1)
        sph = self.kind == SPHERE
        r = self.size[sph, 0][:, None]
        lo[sph], hi[sph] = -r, r
        mid, half = (lo + hi) / 2, (hi - lo) / 2
        return mid[:, None, :] + CUBE[None] * half[:, None, :]


def _rotate(R: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Directions ``d`` (3×…, world) in a primitive's frame, ``R^T d``, one array per axis.

    Scenery and cars only turn about the vertical, so ``R[2] == (0, 0, 1)`` is common and
    then the vertical component is shared and the horizontal ones cost four multiplies.
    """
    r = R.astype(F32)
    if R[2, 2] == 1.0 and R[2, 0] == 0.0 and R[2, 1] == 0.0:
        return d[0] * r[0, 0] + d[1] * r[1, 0], d[0] * r[0, 1] + d[1] * r[1, 1], d[2]
    return tuple(d[0] * r[0, j] + d[1] * r[1, j] + d[2] * r[2, j] for j in range(3))


def intersect(kind: int, size: np.ndarray, o: np.ndarray, d: tuple[np.ndarray, ...]) -> np.ndarray:
    """Ray parameter of the first hit (``inf`` where none) for local origin ``o`` (3,) and
    local directions ``d`` (a tuple of three equally shaped arrays)."""
    inf = F32(np.inf)
    dx, dy, dz = d
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        if kind == PLANE:
            if o[2] <= 0:
                return np.full(dx.shape, inf, F32)
            t = F32(-o[2]) / dz
            return np.where(dz < 0, t, inf)
        if kind == BOX:
            # The first hit on a convex box lies on a face that faces the origin: for each axis
            # where the origin is outside the slab, intersect that face's plane and keep hits
            # whose other two coordinates fall inside the face.
            best = np.full(dx.shape, inf, F32)
            h = size
            for a in range(3):
                if abs(o[a]) <= h[a]:
                    continue
                b, c = (a + 1) % 3, (a + 2) % 3
                t = F32(np.copysign(h[a], o[a]) - o[a]) / d[a]
                ok = np.abs(F32(o[b]) + t * d[b]) <= F32(h[b])
                ok &= np.abs(F32(o[c]) + t * d[c]) <= F32(h[c])
                ok &= t > EPS
                np.copyto(best, t, where=ok & (t < best))
            return best
        if kind == CYLINDER:
            r, height = float(size[0]), float(size[2])
            a = dx * dx + dy * dy
            b = F32(2 * o[0]) * dx + F32(2 * o[1]) * dy
            c = F32(o[0] ** 2 + o[1] ** 2 - r * r)
            disc = b * b - F32(4) * a * c
            t = (-b - np.sqrt(np.maximum(disc, 0))) / (F32(2) * a)
            z = F32(o[2]) + t * dz
            ok = (disc > 0) & (t > EPS) & (z >= 0) & (z <= height) & (c > 0)
            return np.where(ok, t, inf)
        if kind == SPHERE:
            r = float(size[0])
            a = dx * dx + dy * dy + dz * dz
            b = F32(2 * o[0]) * dx + F32(2 * o[1]) * dy + F32(2 * o[2]) * dz
            c = F32(o @ o - r * r)
            disc = b * b - F32(4) * a * c
            t = (-b - np.sqrt(np.maximum(disc, 0))) / (F32(2) * a)
            return np.where((disc > 0) & (t > EPS) & (c > 0), t, inf)
    raise ValueError(f"unknown primitive kind {kind}")


def _bands(rects: list[Rect], pixels: int = 32768) -> list[Rect]:
    """Split rectangles into bands of rows of about ``pixels`` rays (cache-sized arrays)."""
    out = []
    for r0, r1, c0, c1 in rects:
        if r1 <= r0 or c1 <= c0:
            continue
        step = max(1, pixels // (c1 - c0))
        out += [(r, min(r + step, r1), c0, c1) for r in range(r0, r1, step)]
    return out


def cast(
    origin: np.ndarray,
    dirs: np.ndarray,
    prims: Primitives,
    R: np.ndarray,
    c: np.ndarray,
    rects: RectFn,
    max_t: np.ndarray | float = np.inf,
    max_range: float = np.inf,
) -> tuple[np.ndarray, np.ndarray]:
    """Cast a grid of rays (``dirs`` 3×rows×cols, world) from one ``origin`` into the scene.

    ``R`` (K×3×3) and ``c`` (K×3) are the primitives' world poses at this instant; ``rects``
    maps a primitive's world bounding-box corners to the grid rectangles it can cover;
    primitives whose bounding sphere lies entirely beyond ``max_range`` are skipped.
    Returns ``t`` (rows×cols, ``inf`` = no hit within ``max_t``) and the hit primitive index
    (-1 = none).
    """
    rows, cols = dirs.shape[1:]
    tbuf = np.full((rows, cols), np.inf, F32)
    ibuf = np.full((rows, cols), -1, np.int32)
    corners = np.einsum("kij,kvj->kvi", R, prims.local_corners()) + c[:, None, :]
    centre = corners.mean(axis=1)
    radius = np.linalg.norm(corners - centre[:, None], axis=2).max(axis=1)
    near = (np.linalg.norm(centre - origin, axis=1) - radius <= max_range) | (prims.kind == PLANE)
    for k in np.flatnonzero(near):
        kind = int(prims.kind[k])
        o_local = R[k].T @ (origin - c[k])
        todo = [(0, rows, 0, cols)] if kind == PLANE else rects(corners[k])
        for r0, r1, c0, c1 in _bands(todo):
            sub = dirs[:, r0:r1, c0:c1]
            d = sub if kind == SPHERE else _rotate(R[k], sub)  # spheres: rotation-free
            o = origin - c[k] if kind == SPHERE else o_local
            t = intersect(kind, prims.size[k], o, d)
            sub_t = tbuf[r0:r1, c0:c1]
            closer = t < sub_t
            np.copyto(sub_t, t, where=closer)
            np.copyto(ibuf[r0:r1, c0:c1], np.int32(k), where=closer)
    if not np.isscalar(max_t) or np.isfinite(max_t):
        far = tbuf > max_t
        tbuf[far] = np.inf
        ibuf[far] = -1
    return tbuf, ibuf


def _yaw_only(R: np.ndarray) -> bool:
    return bool(np.all(R[:, 2, 2] == 1.0) and np.all(R[:, 2, :2] == 0) and np.all(R[:, :2, 2] == 0))


def to_local(R: np.ndarray, c: np.ndarray, ids: np.ndarray, X: np.ndarray) -> np.ndarray:
    """World points ``X`` (3×n) on primitives ``ids`` (n) in those primitives' frames (3×n).

    All arrays here are structure-of-arrays (3×n): per-axis rows keep numpy on fast paths.
    """
    w = X - c.astype(F32)[ids].T
    if _yaw_only(R):  # R = [[cos, -sin, 0], [sin, cos, 0], [0, 0, 1]]: R^T w in 4 multiplies
        cs, sn = R[:, 0, 0].astype(F32)[ids], R[:, 1, 0].astype(F32)[ids]
        return np.stack([cs * w[0] + sn * w[1], cs * w[1] - sn * w[0], w[2]])
    return np.einsum("nji,jn->in", R.astype(F32)[ids], w)


def to_world(R: np.ndarray, c: np.ndarray | None, ids: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Local points (or, with ``c=None``, vectors) ``Q`` (3×n) of primitives ``ids`` in world."""
    if _yaw_only(R):
        cs, sn = R[:, 0, 0].astype(F32)[ids], R[:, 1, 0].astype(F32)[ids]
        out = np.stack([cs * Q[0] - sn * Q[1], sn * Q[0] + cs * Q[1], Q[2]])
    else:
        out = np.einsum("nij,jn->in", R.astype(F32)[ids], Q)
    return out if c is None else out + c.astype(F32)[ids].T


def surface(prims: Primitives, ids: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, ...]:
    """Local normal (3×n) and 2-D surface coordinates (u, v) of local hit points ``q`` (3×n).

    Planes: (x, y). Box faces: horizontal coordinate along the face and height above the box's
    bottom (top/bottom faces: x, y). Cylinders: arc length around the axis and height.
    Spheres: (x, y) (their texture uses the 3-D point).
    """
    n = np.zeros_like(q)
    u = q[0].copy()
    v = q[1].copy()
    kind = prims.kind[ids]
    n[2, kind == PLANE] = 1
    box = np.flatnonzero(kind == BOX)
    if len(box):
        qb, hb = q[:, box], prims.size[ids[box]].T.astype(F32)
        r = np.abs(qb) / hb  # the face hit is the axis where the point is furthest out
        on_x = (r[0] >= r[1]) & (r[0] >= r[2])
        on_z = ~on_x & (r[2] > r[1])
        on_y = ~on_x & ~on_z
        sign = np.sign(qb)
        n[:, box] = np.stack([on_x * sign[0], on_y * sign[1], on_z * sign[2]])
        u[box] = np.where(on_x, qb[1], qb[0])
        v[box] = np.where(on_z, qb[1], qb[2] + hb[2])
    cyl = np.flatnonzero(kind == CYLINDER)
    if len(cyl):
        qc = q[:, cyl]
        r = np.hypot(qc[0], qc[1])
        n[0, cyl], n[1, cyl] = qc[0] / r, qc[1] / r
        u[cyl] = np.arctan2(qc[1], qc[0]) * prims.size[ids[cyl], 0].astype(F32)
        v[cyl] = qc[2]
    sph = np.flatnonzero(kind == SPHERE)
    if len(sph):
        n[:, sph] = q[:, sph] / prims.size[ids[sph], 0].astype(F32)
    return n, u, v
