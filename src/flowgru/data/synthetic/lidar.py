"""A simulated 64-beam LiDAR (Velodyne HDL-64E-like) with KITTI's mounting.

Velodyne coordinates: x forward, y left, z up. Beams: 64 elevations evenly spaced from +2° to
−24.8°; a full 360° sweep in 0.18° azimuth steps (2000 columns), all taken at the frame's
instant (no motion during the sweep), range ≤ 120 m. The sensor sits 0.27 m behind and 0.08 m
above camera 0: ``x_cam0 = R · x_velo + T`` with ``R`` mapping (forward, left, up) to camera
(z, −x, −y) and ``T = (0, −0.08, −0.27)``.
"""

from __future__ import annotations

import numpy as np

from flowgru.data.synthetic.raycast import EDGES, PLANE, Rect, cast
from flowgru.data.synthetic.scene import Scene

F32 = np.float32
N_BEAMS = 64
EL_TOP, EL_BOTTOM = np.radians(2.0), np.radians(-24.8)
AZ_STEP = np.radians(0.18)
N_AZ = 2000
MAX_RANGE = 120.0
VELO_R = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
VELO_T = np.array([0.0, -0.08, -0.27])


def velo_to_cam0() -> np.ndarray:
    """4×4 transform from Velodyne to camera-0 coordinates (``calib_velo_to_cam``)."""
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = VELO_R, VELO_T
    return T


class SphericalGrid:
    """The beam grid (rows: elevations top to bottom; columns: azimuths from −180°, CCW)."""

    def __init__(self) -> None:
        self.el = np.linspace(EL_TOP, EL_BOTTOM, N_BEAMS)
        self.el_step = (EL_TOP - EL_BOTTOM) / (N_BEAMS - 1)
        self.az = -np.pi + (np.arange(N_AZ) + 0.5) * AZ_STEP
        ce = np.cos(self.el)[:, None]
        self.dirs = np.stack(
            np.broadcast_arrays(
                ce * np.cos(self.az), ce * np.sin(self.az), np.sin(self.el)[:, None]
            )
        ).astype(F32)  # 3×64×2000 unit vectors in Velodyne coordinates

    def rects(self, corners: np.ndarray) -> list[Rect]:
        """Beam-grid rectangles that may see a box with 8 corners (sensor coordinates).

        Azimuth: a convex body whose footprint does not contain the sensor's vertical axis
        spans the azimuth range of its corners (the largest gap between corner azimuths is
        then over 180°). Elevation: bounded by the corners' heights over the smallest and
        largest horizontal distance (the smallest from the footprint's edges).
        """
        xy = corners[:, :2]
        rho = np.hypot(xy[:, 0], xy[:, 1])
        # smallest horizontal distance: over the 12 projected edges (a lower bound)
        a, b = xy[[e[0] for e in EDGES]], xy[[e[1] for e in EDGES]]
        ab = b - a
        w = np.clip(-(a * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-12), 0, 1)
        rho_min = np.hypot(*(a + w[:, None] * ab).T).min()
        rho_max = rho.max()
        z0, z1 = corners[:, 2].min(), corners[:, 2].max()
        el_hi = np.arctan2(z1, rho_min if z1 > 0 else rho_max)
        el_lo = np.arctan2(z0, rho_min if z0 < 0 else rho_max)
        r0 = max(int(np.floor((EL_TOP - el_hi) / self.el_step)) - 1, 0)
        r1 = min(int(np.ceil((EL_TOP - el_lo) / self.el_step)) + 2, N_BEAMS)
        if r1 <= r0:
            return []
        az = np.sort(np.arctan2(xy[:, 1], xy[:, 0]))
        gaps = np.diff(np.concatenate([az, az[:1] + 2 * np.pi]))
        i = int(np.argmax(gaps))
        if gaps[i] <= np.pi or rho_min < 1e-6:
            return [(r0, r1, 0, N_AZ)]
        lo, hi = az[(i + 1) % len(az)], az[i]
        if hi < lo:
            hi += 2 * np.pi
        c0 = int(np.floor((lo + np.pi) / AZ_STEP)) - 1
        span = int(np.ceil((hi + np.pi) / AZ_STEP)) + 2 - c0
        if span >= N_AZ:
            return [(r0, r1, 0, N_AZ)]
        c0 %= N_AZ  # the column range may wrap around ±180°
        end = c0 + span
        if end <= N_AZ:
            return [(r0, r1, c0, end)]
        return [(r0, r1, c0, N_AZ), (r0, r1, 0, end - N_AZ)]


def sweep(scene: Scene, grid: SphericalGrid, f: int) -> np.ndarray:
    """One LiDAR sweep at frame ``f``: N×4 float32 (x, y, z, reflectance), Velodyne frame."""
    T_wv = scene.rig_pose(f) @ velo_to_cam0()
    Rwv, o = T_wv[:3, :3], T_wv[:3, 3]
    dirs = np.einsum("ij,jrc->irc", Rwv.astype(F32), grid.dirs)
    R, c = scene.prim_poses(f)
    Rvw = Rwv.T

    def rects(corners_world: np.ndarray) -> list[Rect]:
        return grid.rects((corners_world - o) @ Rvw.T)

    t, ids = cast(o, dirs, scene.prims, R, c, rects, MAX_RANGE, MAX_RANGE)
    hit = ids >= 0
    pts = grid.dirs[:, hit] * t[hit]
    # reflectance: a property of the material (the ground's asphalt is dark), not the texture
    p = scene.prims.params[ids[hit]]
    refl = np.where(scene.prims.kind[ids[hit]] == PLANE, 0.22, 0.15 + 0.6 * p[:, :3].mean(1))
    return np.concatenate([pts, refl[None].astype(F32)]).T.astype(F32)
