"""Traffic evidence per inference frame: vehicles stopped at, and moving through, the map's stop lines."""

from __future__ import annotations

import math

import numpy as np

from mapcheck.grid.fusion import GridFrame
from mapcheck.logs.types import TrackedObjects

STOPPED_MPS = 0.5
VEHICLE_LABELS = (1, 2, 3)  # car, truck, bus


def _vehicle_speeds(tracks: TrackedObjects | None, grid: GridFrame) -> tuple[np.ndarray, np.ndarray]:
    """(indices, speeds in m/s) of the tracked vehicles seen within a second of the grid's stamp."""
    if tracks is None or not tracks.n or abs(grid.stamp_ns - tracks.stamp_ns) > 1_000_000_000:
        return np.zeros(0, np.int64), np.zeros(0)
    idx = np.flatnonzero(np.isin(tracks.label, VEHICLE_LABELS))
    v = tracks.velocity_mps[idx]
    return idx, np.hypot(v[:, 0], v[:, 1])


def stopped_vehicles(
    tracks: TrackedObjects | None, grid: GridFrame, prev: GridFrame | None
) -> tuple[tuple[float, float, float], ...]:
    """Stationary vehicles at the grid's stamp, (x_m, y_m, yaw_rad) in the map frame.

    Tracked cars, trucks and buses slower than 0.5 m/s seen within the last second, and the ego when it moved
    slower than that since the previous grid.
    """
    idx, speed = _vehicle_speeds(tracks, grid)
    keep = idx[speed < STOPPED_MPS]
    out = [] if tracks is None else [
        (float(tracks.xy_m[k, 0]), float(tracks.xy_m[k, 1]), float(tracks.yaw_rad[k])) for k in keep
    ]
    if prev is not None and grid.stamp_ns > prev.stamp_ns:
        a, b = prev.map_T_ego.to_se2(), grid.map_T_ego.to_se2()
        dt = (grid.stamp_ns - prev.stamp_ns) / 1e9
        if math.hypot(b.x_m - a.x_m, b.y_m - a.y_m) / dt < STOPPED_MPS:
            c, s_ = math.cos(b.yaw_rad), math.sin(b.yaw_rad)
            out.append((b.x_m + 1.4 * c, b.y_m + 1.4 * s_, b.yaw_rad))  # vehicle centre, 1.4 m ahead of the axle
    return tuple(out)


MOVING_MPS = 3.0


def moving_vehicles(
    tracks: TrackedObjects | None, grid: GridFrame
) -> tuple[tuple[float, float, float, float, float], ...]:
    """Tracked cars, trucks and buses faster than MOVING_MPS at the grid's stamp: (id, x_m, y_m, vx, vy), map frame."""
    idx, speed = _vehicle_speeds(tracks, grid)
    if tracks is None or not idx.shape[0]:
        return ()
    xy, v = tracks.xy_m, tracks.velocity_mps
    return tuple(
        (float(tracks.track_id[k]), float(xy[k, 0]), float(xy[k, 1]), float(v[k, 0]), float(v[k, 1]))
        for k in idx[speed > MOVING_MPS]
    )
