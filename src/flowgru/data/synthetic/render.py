"""Camera 2 frames: image, depth along the optical axis, backward flow and occlusion.

Pixel convention (chosen to match the Eigen/KITTI LiDAR convention, which maps a projected
point (u, v) to pixel (round(u) − 1, round(v) − 1)): the centre of image pixel (col, row) is at
(u, v) = (col + 1, row + 1) in the coordinates of ``P_rect_02``. The camera ray of that pixel
is ``K⁻¹ [col + 1, row + 1, 1]`` (unit z, so the ray parameter of a hit is its depth), and a
point projecting to (u, v) lands on pixel coordinates (u − 1, v − 1); flows are differences
of pixel coordinates, so the offset cancels in them.

Camera 2 is camera 0 shifted 6 cm to the left (``x2 = x0 + 0.06``, ``P_rect_02[0, 3] =
fx · 0.06``), with the same orientation; the scene's rig frame is camera 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flowgru.data.synthetic import textures as tx
from flowgru.data.synthetic.layout import BARK, CAR, FACADE, FOLIAGE, GLASS, GROUND
from flowgru.data.synthetic.raycast import EDGES, Rect, cast, surface, to_local, to_world
from flowgru.data.synthetic.scene import Scene

F32 = np.float32
CAM2_OFFSET = 0.06
MAX_RANGE = 250.0  # camera hits beyond this distance count as sky (depth PNGs stop at 256 m)
NEAR = 0.05
CHUNK = 16384
SUN = np.array([0.45, -0.35, 0.82]) / np.linalg.norm([0.45, -0.35, 0.82])
HAZE = np.array([0.78, 0.83, 0.88], F32)


@dataclass(frozen=True)
class Intrinsics:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def kitti(cls, width: int, height: int) -> Intrinsics:
        """KITTI-like rectified intrinsics (fx ≈ 721.5 at 1242 wide), square pixels."""
        f = 721.5377 * width / 1242.0
        return cls(width, height, f, f, 609.5593 * width / 1242.0, 172.854 * height / 375.0)

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])


def cam2_pose(scene: Scene, f: int) -> np.ndarray:
    """Camera-2-to-world 4×4 at frame ``f``."""
    T = scene.rig_pose(f).copy()
    T[:3, 3] -= CAM2_OFFSET * T[:3, 0]
    return T


class PinholeGrid:
    """The camera's ray grid and its culling rectangles (projected, near-clipped boxes)."""

    def __init__(self, intr: Intrinsics) -> None:
        self.intr = intr
        cols = (np.arange(intr.width) + 1 - intr.cx) / intr.fx
        rows = (np.arange(intr.height) + 1 - intr.cy) / intr.fy
        self.x = np.broadcast_to(cols[None, :], (intr.height, intr.width)).astype(F32)
        self.y = np.broadcast_to(rows[:, None], (intr.height, intr.width)).astype(F32)

    def world_dirs(self, Rwc: np.ndarray) -> np.ndarray:
        """Ray directions (3×H×W, world) of a camera with rotation ``Rwc`` (unit camera z)."""
        r = Rwc.astype(F32)
        return np.stack([self.x * r[i, 0] + self.y * r[i, 1] + r[i, 2] for i in range(3)])

    def rects(self, corners_cam: np.ndarray) -> list[Rect]:
        """Pixel rectangle covering a box given by its 8 corners in camera coordinates."""
        z = corners_cam[:, 2]
        pts = [corners_cam[z > NEAR]]
        for a, b in EDGES:  # where an edge crosses the near plane, add the crossing point
            if (z[a] > NEAR) != (z[b] > NEAR):
                w = (NEAR - z[a]) / (z[b] - z[a])
                pts.append((corners_cam[a] + w * (corners_cam[b] - corners_cam[a]))[None])
        p = np.concatenate(pts)
        if not len(p):
            return []
        i = self.intr
        col = i.fx * p[:, 0] / p[:, 2] + i.cx - 1
        row = i.fy * p[:, 1] / p[:, 2] + i.cy - 1
        c0, c1 = max(int(np.floor(col.min())), 0), min(int(np.ceil(col.max())) + 1, i.width)
        r0, r1 = max(int(np.floor(row.min())), 0), min(int(np.ceil(row.max())) + 1, i.height)
        return [(r0, r1, c0, c1)] if r1 > r0 and c1 > c0 else []


def cast_camera(scene: Scene, grid: PinholeGrid, f: int) -> dict[str, np.ndarray]:
    """Ray-cast camera 2 at frame ``f`` and work out the surface geometry of every hit.

    Returns ``t`` (H×W depth, inf = sky), ``ids`` (H×W primitive, -1 = sky), ``dirs`` (3×H×W
    world) and, for the hit pixels ``idx`` (flat indices): primitive ``k``, world point,
    local point ``q``, local and world normals, surface coordinates ``u, v`` and distance.
    """
    T = cam2_pose(scene, f)
    Rwc, C = T[:3, :3], T[:3, 3]
    dirs = grid.world_dirs(Rwc)
    R, c = scene.prim_poses(f)
    Rcw = Rwc.T

    def rects(corners_world: np.ndarray) -> list[Rect]:
        return grid.rects((corners_world - C) @ Rcw.T)

    norm = np.sqrt(grid.x * grid.x + grid.y * grid.y + F32(1))
    t, ids = cast(C, dirs, scene.prims, R, c, rects, F32(MAX_RANGE) / norm, MAX_RANGE)
    idx = np.flatnonzero(ids >= 0)
    k = ids.reshape(-1)[idx]
    d = dirs.reshape(3, -1)[:, idx]  # 3×n, structure of arrays from here on
    tv = t.reshape(-1)[idx]
    dist = tv * norm.reshape(-1)[idx]
    n = len(idx)
    world, q, n_loc, n_world = (np.empty((3, n), F32) for _ in range(4))
    u, v = np.empty(n, F32), np.empty(n, F32)
    for a in range(0, n, CHUNK):  # cache-sized chunks
        b = min(a + CHUNK, n)
        world[:, a:b] = C.astype(F32)[:, None] + tv[a:b] * d[:, a:b]
        q[:, a:b] = to_local(R, c, k[a:b], world[:, a:b])
        n_loc[:, a:b], u[a:b], v[a:b] = surface(scene.prims, k[a:b], q[:, a:b])
        n_world[:, a:b] = to_world(R, None, k[a:b], n_loc[:, a:b])
    return {
        "t": t,
        "ids": ids,
        "dirs": dirs,
        "R": R,
        "c": c,
        "C": C,
        "Rwc": Rwc,
        "idx": idx,
        "k": k,
        "tv": tv,
        "d": d,
        "world": world,
        "q": q,
        "n_loc": n_loc,
        "n_world": n_world,
        "u": u,
        "v": v,
        "dist": dist,
    }


def _albedo(scene: Scene, m: int, sel: np.ndarray, hit: dict, fp: np.ndarray) -> np.ndarray:
    """Texture colour (n×3) of the hit pixels ``sel`` (indices into the hit arrays), which all
    show material ``m``."""
    q, u, v, f = hit["q"], hit["u"][sel], hit["v"][sel], fp[sel]
    if m == GROUND:
        s, dd = scene.street.to_sd(q[0, sel], q[1, sel])
        return tx.ground(s, dd, f, scene.ground_params())
    p = scene.prims.params[hit["k"][sel]].astype(F32)  # per-pixel parameters of its primitive
    if m == FOLIAGE:
        return tx.foliage(q[:, sel], f, p)
    fn = {FACADE: tx.facade, CAR: tx.car_paint, GLASS: tx.car_glass, BARK: tx.bark}[m]
    return fn(u, v, f, p)


def shade(scene: Scene, grid: PinholeGrid, hit: dict[str, np.ndarray]) -> np.ndarray:
    """Colour every pixel: textured, Lambert-lit surfaces in light haze; sky elsewhere.

    Pixels are grouped by material and textured in chunks of ``CHUNK`` (numpy is several
    times faster on arrays that stay in the CPU cache).
    """
    h, w = hit["t"].shape
    img = np.empty((h * w, 3), F32)
    sky = np.ones(h * w, bool)
    idx, k = hit["idx"], hit["k"]
    sky[idx] = False
    sky_idx = np.flatnonzero(sky)
    flat_dirs = hit["dirs"].reshape(3, -1)
    for a in range(0, len(sky_idx), CHUNK):
        sel = sky_idx[a : a + CHUNK]
        img[sel] = tx.sky(flat_dirs[:, sel])
    n_world, d, dist = hit["n_world"], hit["d"], hit["dist"]
    # |cos| of the incidence angle (d has unit camera z, so |d| = dist / t)
    cos = np.abs((n_world * d).sum(0)) * hit["tv"] / dist
    fp = dist / F32(grid.intr.fx) / np.maximum(cos, F32(0.2))
    mat = scene.prims.material[k].astype(np.int8)
    order = np.argsort(mat, kind="stable")  # radix sort: pixels grouped by material
    edges = np.searchsorted(mat[order], np.arange(FOLIAGE + 2))
    sun = SUN.astype(F32)
    for m in range(FOLIAGE + 1):
        for a in range(edges[m], edges[m + 1], CHUNK):
            sel = order[a : min(a + CHUNK, edges[m + 1])]
            albedo = _albedo(scene, m, sel, hit, fp)
            light = F32(0.45) + F32(0.6) * np.clip(sun @ n_world[:, sel], 0, 1)
            fog = np.exp(-dist[sel] / F32(700.0))
            img[idx[sel]] = albedo * (light * fog)[:, None] + HAZE * (F32(1) - fog)[:, None]
    return np.clip(img * F32(255) + F32(0.5), 0, 255).astype(np.uint8).reshape(h, w, 3)


def backward_flow(
    scene: Scene, grid: PinholeGrid, hit: dict[str, np.ndarray], f: int, prev_ids: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Exact backward flow (H×W×2, frame f into f − 1) and occlusion mask (H×W bool).

    Each surface point is carried in its primitive's frame to the primitive's pose at f − 1
    and projected with camera 2 at f − 1; sky pixels get the rotation-only flow of points at
    infinity. A pixel is marked occluded (True) when it is sky, its point falls behind the
    camera or outside the image at f − 1, faces away from the camera at f − 1, or when any of
    the four pixels that bilinear sampling reads at f − 1 shows another primitive (the point
    was hidden, or the sample straddles a depth edge).
    """
    intr = grid.intr
    h, w = hit["t"].shape
    T1 = cam2_pose(scene, f - 1)
    R1c, C1 = T1[:3, :3].T.astype(F32), T1[:3, 3].astype(F32)  # world -> camera at f − 1
    idx, k = hit["idx"], hit["k"]
    R1, c1 = scene.prim_poses(f - 1)
    moving = scene.prims.parent >= 0
    u, v, z = (np.empty(h * w, F32) for _ in range(3))
    occ = np.ones(h * w, bool)  # sky stays occluded

    def project(sel: np.ndarray, cam: np.ndarray) -> None:
        z[sel] = cam[2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u[sel] = F32(intr.fx) * cam[0] / cam[2] + F32(intr.cx - 1)
            v[sel] = F32(intr.fy) * cam[1] / cam[2] + F32(intr.cy - 1)

    sky = np.flatnonzero(hit["ids"].reshape(-1) < 0)
    dirs = hit["dirs"].reshape(3, -1)
    for a in range(0, len(sky), CHUNK):  # sky: a direction at infinity, rotation only
        sel = sky[a : a + CHUNK]
        project(sel, R1c @ dirs[:, sel])
    for a in range(0, len(idx), CHUNK):
        b = min(a + CHUNK, len(idx))
        # static scenery keeps its world point; points on cars move with their car's pose
        x, n = hit["world"][:, a:b], hit["n_world"][:, a:b]
        mv = np.flatnonzero(moving[k[a:b]])
        if len(mv):
            x, n, km = x.copy(), n.copy(), k[a:b][mv]
            x[:, mv] = to_world(R1, c1, km, hit["q"][:, a:b][:, mv])
            n[:, mv] = to_world(R1, None, km, hit["n_loc"][:, a:b][:, mv])
        rel = x - C1[:, None]
        project(idx[a:b], R1c @ rel)
        occ[idx[a:b]] = (n * rel).sum(0) >= 0  # faces away from the camera at f − 1
    gx = np.tile(np.arange(w, dtype=F32), h)
    gy = np.repeat(np.arange(h, dtype=F32), w)
    flow = np.stack([u - gx, v - gy], 1)
    occ |= (z <= NEAR) | ~(u >= 0) | ~(u <= w - 1) | ~(v >= 0) | ~(v <= h - 1)
    ok = np.flatnonzero(~occ)
    u0 = u[ok].astype(np.int64)  # in range, so truncation is floor
    v0 = v[ok].astype(np.int64)
    u1, v1 = np.minimum(u0 + 1, w - 1), np.minimum(v0 + 1, h - 1)
    mine = hit["ids"].reshape(-1)[ok]
    same = (prev_ids[v0, u0] == mine) & (prev_ids[v0, u1] == mine)
    same &= (prev_ids[v1, u0] == mine) & (prev_ids[v1, u1] == mine)
    occ[ok[~same]] = True
    flow[~np.isfinite(flow).all(1)] = 0
    return flow.reshape(h, w, 2).astype(F32), occ.reshape(h, w)
