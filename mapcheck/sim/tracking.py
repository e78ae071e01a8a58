"""Simulated perception: the tracked-objects model and the smooth noise behind pose and GNSS errors.

``Tracker`` reports the traffic agents as a perception stack would (range-limited, lidar-visible, with misses,
noise and id switches); ``_OU`` is the Ornstein-Uhlenbeck process used for localization drift and GNSS bias.
"""

from __future__ import annotations

import math

import numpy as np

from mapcheck.logs.types import TrackedObjects
from mapcheck.typing import FloatArray


class _OU:
    """A smooth zero-mean random process (Ornstein-Uhlenbeck) with stationary std ``sigma``."""

    def __init__(self, rng: np.random.Generator, sigma: FloatArray, tau_s: float, dt: float) -> None:
        self.rng, self.sigma = rng, np.asarray(sigma, dtype=np.float64)
        self.phi = math.exp(-dt / tau_s)
        self.value = rng.normal(0.0, 1.0, self.sigma.shape) * self.sigma

    def step(self) -> FloatArray:
        self.value = self.phi * self.value + math.sqrt(1 - self.phi**2) * self.sigma * self.rng.normal(
            0.0, 1.0, self.sigma.shape)
        return self.value


class Tracker:
    """Tracked objects as a perception stack reports them.

    Range-limited, lidar-visible (``min_points`` returns), with misses, noise and id switches (a new id after a
    switch or after more than ``lost_after_s`` unseen).
    """

    def __init__(self, rng: np.random.Generator, range_m: float, miss: float, id_switch: float,
                 lost_after_s: float = 1.0, min_points: int = 3) -> None:
        self.rng, self.range_m, self.miss, self.id_switch = rng, range_m, miss, id_switch
        self.lost_after_s, self.min_points = lost_after_s, min_points
        self._ids: dict[int, tuple[int, float]] = {}  # agent -> (track id, last seen s)
        self._next = 1

    def observe(self, stamp_ns: int, t_s: float, ego_xy: FloatArray, agents: FloatArray, agent_ids: list[int],
                labels: list[int], hits: FloatArray) -> TrackedObjects:
        """``agents`` (N, 7) rows x, y, yaw, vx, vy, length, width; ``hits`` lidar returns per agent."""
        n = len(agent_ids)
        r = np.hypot(agents[:, 0] - ego_xy[0], agents[:, 1] - ego_xy[1]) if n else np.zeros(0)
        u = self.rng.random(n)
        det = (r <= self.range_m) & (hits >= self.min_points) & (u >= self.miss)
        tid, keep = [], np.flatnonzero(det)
        for i in keep:
            aid = agent_ids[i]
            prev = self._ids.get(aid)
            if prev is None or t_s - prev[1] > self.lost_after_s or self.rng.random() < self.id_switch:
                prev = (self._next, t_s)
                self._next += 1
            self._ids[aid] = (prev[0], t_s)
            tid.append(prev[0])
        a = agents[keep]
        m = len(keep)
        sig = 0.1 + 0.005 * r[keep]
        return TrackedObjects(
            stamp_ns=int(stamp_ns),
            frame_id="map",
            track_id=np.array(tid, np.int64),
            label=np.array([labels[i] for i in keep], np.uint8),
            xy_m=a[:, :2] + self.rng.normal(0.0, 1.0, (m, 2)) * sig[:, None],
            yaw_rad=a[:, 2] + self.rng.normal(0.0, 0.05, m),
            velocity_mps=a[:, 3:5] + self.rng.normal(0.0, 0.2, (m, 2)),
            size_m=a[:, 5:7] * (1.0 + self.rng.normal(0.0, 0.05, (m, 2))),
        )
