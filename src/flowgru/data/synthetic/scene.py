"""Procedural street scenes from a seed: layout, primitives and every pose over time.

The street (``street.Street``) is cut into 40 m blocks; each block's buildings, poles, trees,
parked and moving cars are drawn from a generator seeded by (seed, block), so scenery does not
depend on how many frames are rendered. The ego vehicle drives in a right-hand lane with a
cruise/brake speed profile, weaving slightly and pitching under braking; its rig frame is
camera 0 (x right, y down, z forward) 1.65 m above the road.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flowgru.data.synthetic.layout import (
    BLOCK,
    GROUND,
    LANE,
    Builder,
    add_block_side,
    add_car,
    yaw_matrix,
)
from flowgru.data.synthetic.raycast import PLANE, Primitives
from flowgru.data.synthetic.street import Street, accelerations, speed_profile

DT = 0.1  # 10 Hz, like KITTI
CAM_HEIGHT = 1.65


@dataclass
class Scene:
    seed: int
    frames: int
    street: Street
    lanes: int
    half: float  # road half-width including parking strips (m)
    walk: float  # sidewalk width (m)
    prims: Primitives
    mover_s0: np.ndarray  # (M,) arc length at frame 0 (lead car: gap to the ego)
    mover_v: np.ndarray  # (M,) speed along s (m/s, < 0 = oncoming)
    mover_d: np.ndarray  # (M,) lateral position
    mover_lead: np.ndarray  # (M,) bool: follows the ego's speed profile
    ego_s: np.ndarray  # (F,)
    ego_d: np.ndarray  # (F,)
    ego_pitch: np.ndarray  # (F,) radians, > 0 = nose down
    ego_yaw: np.ndarray  # (F,) heading relative to the street (the weave's slope)

    def ground_params(self) -> np.ndarray:
        return np.array([self.half, self.walk, self.lanes, self.seed % 100003], float)

    def body_poses(self, f: int) -> tuple[np.ndarray, np.ndarray]:
        """World rotation (M×3×3) and position (M×3) of every moving car at frame ``f``."""
        lead_s = self.ego_s[min(f, len(self.ego_s) - 1)] + self.mover_s0
        s = np.where(self.mover_lead, lead_s, self.mover_s0 + self.mover_v * f * DT)
        xy, psi = self.street.place(s, self.mover_d)
        psi = psi + np.where(self.mover_v < 0, np.pi, 0.0)
        c = np.concatenate([xy, np.zeros((len(s), 1))], 1)
        return yaw_matrix(psi), c

    def prim_poses(self, f: int) -> tuple[np.ndarray, np.ndarray]:
        """World pose (K×3×3, K×3) of every primitive at frame ``f`` (static or on a car)."""
        p = self.prims
        R, c = p.offset_R.copy(), p.offset_t.copy()
        moving = p.parent >= 0
        if moving.any():
            bR, bc = self.body_poses(f)
            par = p.parent[moving]
            R[moving] = bR[par] @ p.offset_R[moving]
            c[moving] = np.einsum("nij,nj->ni", bR[par], p.offset_t[moving]) + bc[par]
        return R, c

    def rig_pose(self, f: int) -> np.ndarray:
        """Camera-0-to-world 4×4 at frame ``f`` (camera axes: x right, y down, z forward)."""
        s, d, theta = self.ego_s[f], self.ego_d[f], self.ego_pitch[f]
        xy, psi = self.street.place(s, d)
        psi = float(psi) + self.ego_yaw[f]  # heading follows the weave
        fwd = np.array([np.cos(psi) * np.cos(theta), np.sin(psi) * np.cos(theta), -np.sin(theta)])
        right = np.array([np.sin(psi), -np.cos(psi), 0.0])
        down = np.cross(fwd, right)
        T = np.eye(4)
        T[:3, :3] = np.stack([right, down, fwd], 1)
        T[:3, 3] = [xy[0], xy[1], CAM_HEIGHT]
        return T


def build_scene(seed: int, frames: int) -> Scene:
    """Generate the scene of one drive (deterministic in ``seed``)."""
    rng = np.random.default_rng([seed, 1])
    lanes = int(rng.choice([2, 4]))
    half, walk = lanes * LANE / 2 + 2.3, rng.uniform(2.0, 4.0)
    kappa = 0.0 if rng.random() < 0.2 else rng.choice([-1, 1]) / rng.uniform(35.0, 120.0)
    s_a = rng.uniform(5.0, 40.0)
    s_b = s_a + (np.radians(rng.uniform(25, 90)) / abs(kappa) if kappa else 0.0)
    street = Street(float(s_a), float(s_b), float(kappa))
    ego_lane = -LANE / 2 - LANE * int(rng.integers(lanes // 2))
    # two extra frames so that the last frame's acceleration (pitch) is a central difference
    # and a shorter drive is an exact prefix of a longer one
    ego_s = speed_profile(np.random.default_rng([seed, 2]), frames + 2, DT)
    amp, wave, phase = rng.uniform(0, 0.3), rng.uniform(60, 120), rng.uniform(0, 2 * np.pi)
    ego_d = ego_lane + amp * np.sin(2 * np.pi * ego_s / wave + phase)
    ego_pitch = -0.004 * accelerations(ego_s, DT)[:frames]
    ego_s, ego_d = ego_s[:frames], ego_d[:frames]
    ego_yaw = np.arctan(amp * 2 * np.pi / wave * np.cos(2 * np.pi * ego_s / wave + phase))
    lane_centres = [-lanes * LANE / 2 + LANE * (k + 0.5) for k in range(lanes)]
    lane_speed = {y: (rng.uniform(6, 14) * (1 if y < 0 else -1)) for y in lane_centres}

    b = Builder()
    b.add(PLANE, (0, 0, 0), GROUND, [half, walk, lanes, seed % 100003])
    movers: list[tuple[float, float, float, bool]] = []
    if rng.random() < 0.6:  # a lead car in the ego lane, keeping its distance
        movers.append((rng.uniform(12, 30), 0.0, ego_lane, True))
        add_car(b, rng, len(movers) - 1)
    s_end = ego_s[-1] + 300.0 + 15.0 * frames * DT
    for j in range(-3, int(np.ceil(s_end / BLOCK)) + 1):
        brng = np.random.default_rng([seed, 3, j + 1000])
        s0 = j * BLOCK
        for side in (-1, 1):
            add_block_side(b, brng, street, s0, side, half, walk)
        for y in lane_centres:  # moving traffic, one car per lane per block at most
            if abs(y - ego_lane) < 0.1 or brng.random() > 0.55:
                continue
            movers.append((s0 + brng.uniform(0, 25), lane_speed[y], y, False))
            add_car(b, brng, len(movers) - 1)
    m = np.array(movers, float).reshape(-1, 4)
    return Scene(
        seed,
        frames,
        street,
        lanes,
        half,
        walk,
        b.pack(),
        m[:, 0],
        m[:, 1],
        m[:, 2],
        m[:, 3].astype(bool),
        ego_s,
        ego_d,
        ego_pitch,
        ego_yaw,
    )
