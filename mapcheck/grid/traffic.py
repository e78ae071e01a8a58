"""Traffic history: decaying, direction-encoded trajectories of moving tracked objects.

For each new TrackedObjects, every object faster than ``min_speed_mps`` deposits weight ``dt`` (seconds since
its previous update, at most ``max_dt_s``) on the cells swept by its footprint since that update (the convex hull
of the previous and the current oriented box). Three map-frame layers accumulate: ``D`` (object-seconds),
``C`` = sum of weight x cos(heading of motion, map) and ``S`` likewise with sin. Everything decays with
``exp(-age / decay_s)``; to avoid touching every cell per update, deposits are scaled by a growing gain
``exp((t - t0) / decay_s)`` and read back with the inverse (renormalized when the gain grows large).

At crop time, with the ego heading psi and D the decayed weight: ``traffic_density = 1 - exp(-D / density_ref_s)``
and (traffic_cos, traffic_sin) = density x the mean unit direction of motion rotated into the ego frame
(so (1, 0) is "moving the same way as the ego", (0, 1) "crossing from right to left").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from mapcheck.geo import SE3
from mapcheck.grid.accumulator import WorldLayers
from mapcheck.grid.camera import MAP_FRAME_IDS
from mapcheck.logs.types import TrackedObjects
from mapcheck.typing import AnyArray, FloatArray

TRAFFIC_LAYERS: dict[str, tuple[float, type[np.generic]]] = {
    "traffic_d": (0.0, np.float32),
    "traffic_c": (0.0, np.float32),
    "traffic_s": (0.0, np.float32),
}


@dataclass(frozen=True)
class TrafficParams:
    """Constants of the traffic layers."""

    decay_s: float = 20.0
    min_speed_mps: float = 1.0
    max_dt_s: float = 0.5
    first_dt_s: float = 0.1
    density_ref_s: float = 0.5
    forget_s: float = 2.0
    max_jump_m: float = 10.0


@dataclass
class _Last:
    stamp_ns: int
    corners_map: FloatArray  # (4, 2)


def footprint_corners(xy: FloatArray, yaw_rad: float, length_m: float, width_m: float) -> FloatArray:
    """(4, 2) corners of an oriented box in the map frame."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    hl, hw = 0.5 * max(length_m, 0.3), 0.5 * max(width_m, 0.3)
    local = np.array([[hl, hw], [hl, -hw], [-hl, -hw], [-hl, hw]])
    return np.asarray(local @ np.array([[c, s], [-s, c]]) + np.asarray(xy, dtype=np.float64), dtype=np.float64)


class TrafficHistory:
    """Deposits moving objects into the traffic layers of a WorldLayers and reads them back decayed."""

    def __init__(self, params: TrafficParams) -> None:
        self.p = params
        self.t0_ns: int | None = None
        self._last: dict[int, _Last] = {}

    def _gain(self, world: WorldLayers, stamp_ns: int) -> float:
        if self.t0_ns is None:
            self.t0_ns = stamp_ns
        g = math.exp((stamp_ns - self.t0_ns) * 1e-9 / self.p.decay_s)
        if g > 1e4:  # renormalize: stored values become "as of now"
            for name in TRAFFIC_LAYERS:
                world.layers[name] *= np.float32(1.0 / g)
            self.t0_ns, g = stamp_ns, 1.0
        return g

    def decay_factor(self, stamp_ns: int) -> float:
        """Multiply stored layers by this to read them at ``stamp_ns``."""
        if self.t0_ns is None:
            return 0.0
        return math.exp(-(stamp_ns - self.t0_ns) * 1e-9 / self.p.decay_s)

    def deposit(self, world: WorldLayers, tracks: TrackedObjects, map_T_base: SE3) -> int:
        """Add one TrackedObjects; returns how many moving objects were drawn."""
        p = self.p
        t = tracks.stamp_ns
        xy = np.asarray(tracks.xy_m, dtype=np.float64).reshape(-1, 2)
        vel = np.asarray(tracks.velocity_mps, dtype=np.float64).reshape(-1, 2)
        yaw = np.asarray(tracks.yaw_rad, dtype=np.float64).reshape(-1)
        size = np.asarray(tracks.size_m, dtype=np.float64).reshape(-1, 2)
        if tracks.frame_id not in MAP_FRAME_IDS:  # vehicle frame: bring into the map frame
            pose = map_T_base.to_se2()
            xy = pose.apply(xy)
            c, s = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
            vel = vel @ np.array([[c, s], [-s, c]])
            yaw = yaw + pose.yaw_rad
        self._last = {k: v for k, v in self._last.items() if (t - v.stamp_ns) * 1e-9 <= p.forget_s}
        speed = np.hypot(vel[:, 0], vel[:, 1])
        moving = np.flatnonzero(np.isfinite(speed) & (speed > p.min_speed_mps) & np.all(np.isfinite(xy), axis=1))
        if moving.shape[0] == 0:
            return 0
        gain = self._gain(world, t)
        m = world.grid.pixel_T_map()
        polys: list[AnyArray] = []
        weights, cosv, sinv = [], [], []
        for k in moving:
            tid = int(tracks.track_id[k])
            corners = footprint_corners(xy[k], float(yaw[k]), float(size[k, 0]), float(size[k, 1]))
            last = self._last.get(tid)
            self._last[tid] = _Last(t, corners)
            jump = np.inf if last is None else float(np.linalg.norm(last.corners_map[0] - corners[0]))
            if last is not None and 0 < t - last.stamp_ns and jump < p.max_jump_m:
                dt = min((t - last.stamp_ns) * 1e-9, p.max_dt_s)
                hull_map = np.vstack([last.corners_map, corners])
            elif last is not None and t == last.stamp_ns:
                continue  # the same update seen again
            else:
                dt, hull_map = p.first_dt_s, corners
            uv = hull_map @ m[:2, :2].T + m[:2, 2]
            polys.append(cv2.convexHull(np.round(uv * 16).astype(np.int32)))
            weights.append(dt * gain)
            cosv.append(vel[k, 0] / speed[k])
            sinv.append(vel[k, 1] / speed[k])
        if not polys:
            return 0
        n = world.grid.size
        all_pts = np.vstack([q.reshape(-1, 2) for q in polys]) / 16.0
        u0, v0 = max(0, int(all_pts[:, 0].min()) - 1), max(0, int(all_pts[:, 1].min()) - 1)
        u1, v1 = min(n, int(all_pts[:, 0].max()) + 2), min(n, int(all_pts[:, 1].max()) + 2)
        if u0 >= u1 or v0 >= v1:
            return 0
        label = np.zeros((v1 - v0, u1 - u0), np.int32)
        off = np.array([u0 * 16, v0 * 16], np.int32)
        for i, q in enumerate(polys):
            cv2.fillConvexPoly(label, (q.reshape(-1, 2) - off).astype(np.int32), i + 1, lineType=cv2.LINE_8, shift=4)
        hit = label > 0
        idx = label[hit] - 1
        w = np.asarray(weights, np.float32)[idx]
        world.layers["traffic_d"][v0:v1, u0:u1][hit] += w
        world.layers["traffic_c"][v0:v1, u0:u1][hit] += w * np.asarray(cosv, np.float32)[idx]
        world.layers["traffic_s"][v0:v1, u0:u1][hit] += w * np.asarray(sinv, np.float32)[idx]
        return len(polys)

    def channels(self, d: AnyArray, c: AnyArray, s: AnyArray, stamp_ns: int, ego_yaw_rad: float) -> AnyArray:
        """(3, H, W) float32 traffic_cos, traffic_sin, traffic_density from cropped D, C, S layers."""
        f = np.float32(self.decay_factor(stamp_ns))
        dd = np.maximum(d * f, 0.0)
        density = 1.0 - np.exp(-dd / np.float32(self.p.density_ref_s))
        on = dd > 1e-6
        safe = np.where(on, d, 1.0)
        ce, se = np.float32(math.cos(ego_yaw_rad)), np.float32(math.sin(ego_yaw_rad))
        cos_rel = (c * ce + s * se) / safe
        sin_rel = (s * ce - c * se) / safe
        norm = np.maximum(np.hypot(cos_rel, sin_rel), 1.0)  # a mean of unit vectors has length <= 1
        out = np.zeros((3, *d.shape), np.float32)
        out[0] = np.where(on, density * cos_rel / norm, 0.0)
        out[1] = np.where(on, density * sin_rel / norm, 0.0)
        out[2] = np.where(on, density, 0.0)
        return out
