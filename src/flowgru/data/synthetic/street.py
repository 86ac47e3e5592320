"""The street's centre line and the motions that follow it.

World frame: x, y horizontal, z up, ground at z = 0. The centre line starts along +x at the
origin, runs straight to ``s_a``, bends with constant curvature ``kappa`` (left for > 0) to
``s_b``, then runs straight again. Street coordinates of a ground point are ``s`` (arc length
of the nearest centre-line point) and ``d`` (signed distance to the left). Scenery, cars and the
ego vehicle are all placed in (s, d), so everything follows the bend.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Street:
    s_a: float
    s_b: float
    kappa: float

    def frame(self, s: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Centre-line point (…×2) and heading (…) at arc length ``s``."""
        s = np.asarray(s, np.float64)
        k = self.kappa
        s1 = np.clip(s, None, self.s_a)  # length on the first straight
        s2 = np.clip(s, self.s_a, self.s_b) - self.s_a  # length on the arc
        s3 = np.clip(s, self.s_b, None) - self.s_b  # length on the last straight
        psi = k * s2
        if abs(k) < 1e-9:
            x, y = s1 + s2, np.zeros_like(s)
        else:
            x = s1 + np.sin(psi) / k
            y = (1 - np.cos(psi)) / k
        x = x + s3 * np.cos(psi)
        y = y + s3 * np.sin(psi)
        return np.stack([x, y], -1), psi

    def place(self, s: np.ndarray | float, d: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """World xy (…×2) of street coordinates (s, d) and the local heading there."""
        p, psi = self.frame(s)
        normal = np.stack([-np.sin(psi), np.cos(psi)], -1)
        return p + np.asarray(d)[..., None] * normal, psi

    def to_sd(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Street coordinates (s, d) of world ground points (float32 arrays of any shape).

        Each of the three pieces gives (s, d); a piece is valid where its s lies in its range,
        and the valid piece with the smallest |d| wins (points that no piece covers, far
        inside a sharp bend, fall back to the smallest |d| of all).
        """
        x = x.astype(np.float64)
        y = y.astype(np.float64)
        cands = [(x, y, x <= self.s_a)]
        k = self.kappa
        pb, _ = self.frame(self.s_b)
        pbx, pby = float(pb[0]), float(pb[1])
        psi_b = k * (self.s_b - self.s_a)
        if abs(k) >= 1e-9:
            cx, cy = self.s_a, 1.0 / k  # centre of the arc
            rx, ry = x - cx, y - cy
            rho = np.hypot(rx, ry)
            # angle swept from the arc's start, whose radius vector is (0, -1/k)
            ang = np.arctan2(rx, -ry) if k > 0 else np.arctan2(rx, ry)
            s_arc = self.s_a + ang / abs(k)
            d_arc = np.sign(k) * (1.0 / abs(k) - rho)
            cands.append((s_arc, d_arc, (s_arc >= self.s_a) & (s_arc <= self.s_b)))
        tx, ty = np.cos(psi_b), np.sin(psi_b)
        s3 = self.s_b + (x - pbx) * tx + (y - pby) * ty
        d3 = -(x - pbx) * ty + (y - pby) * tx
        cands.append((s3, d3, s3 >= self.s_b))
        best_s = np.zeros_like(x)
        best_d = np.full_like(x, np.inf)
        for s, d, ok in cands:
            better = ok & (np.abs(d) < np.abs(best_d))
            best_s = np.where(better, s, best_s)
            best_d = np.where(better, d, best_d)
        lost = ~np.isfinite(best_d)
        if lost.any():
            for s, d, _ in cands:
                better = lost & (np.abs(d) < np.abs(np.where(np.isfinite(best_d), best_d, 1e30)))
                best_s = np.where(better, s, best_s)
                best_d = np.where(better, d, best_d)
        return best_s.astype(np.float32), best_d.astype(np.float32)


def speed_profile(rng: np.random.Generator, frames: int, dt: float) -> np.ndarray:
    """Arc length of the ego vehicle at each frame: cruising with braking events.

    Drawn as a sequence of (cruise, brake to a lower speed, hold, accelerate back) events whose
    random draws do not depend on ``frames`` (a longer drive extends a shorter one).
    """
    v_cruise = rng.uniform(7.0, 13.0)
    s = np.zeros(frames)
    v = v_cruise
    schedule: list[tuple[float, float]] = []  # (duration, acceleration)
    while sum(d for d, _ in schedule) < frames * dt + 1:
        cruise = rng.uniform(1.5, 6.0)
        v_low = rng.uniform(0.0, 0.6) * v_cruise
        decel = rng.uniform(2.0, 4.5)
        hold = rng.uniform(0.3, 1.5)
        accel = rng.uniform(1.0, 2.0)
        schedule += [(cruise, 0.0), ((v_cruise - v_low) / decel, -decel), (hold, 0.0)]
        schedule += [((v_cruise - v_low) / accel, accel)]
    ends = np.cumsum([d for d, _ in schedule])
    accs = np.array([a for _, a in schedule])
    for f in range(1, frames):
        a = accs[min(np.searchsorted(ends, f * dt), len(accs) - 1)]
        v_new = max(v + a * dt, 0.0)
        s[f] = s[f - 1] + 0.5 * (v + v_new) * dt
        v = v_new
    return s


def accelerations(s: np.ndarray, dt: float) -> np.ndarray:
    """Longitudinal acceleration per frame (central differences of the arc lengths)."""
    if len(s) < 3:
        return np.zeros_like(s)
    a = np.gradient(np.gradient(s, dt), dt)
    return a
