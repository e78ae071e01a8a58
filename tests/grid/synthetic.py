"""Small, exact synthetic lidar scenes for tests and benchmarks (not the simulator: no materials, no noise model).

A spinning lidar with ``n_beams`` elevation angles and ``n_azimuth`` steps is ray-cast against a planar ground
(``z = slope * x`` in the map frame) and oriented boxes. Ground returns have intensity ``asphalt`` except inside
painted map-frame rectangles (``paint``), box returns ``box_intensity``; all are multiplied by ``scale``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mapcheck.geo import SE2, SE3
from mapcheck.logs.types import GroundLayer, LidarSweep, SensorFrame, TrackedObjects
from mapcheck.typing import FloatArray


@dataclass(frozen=True)
class Box:
    """An oriented box in the map frame: centre, yaw, length (along yaw), width, z range."""

    cx: float
    cy: float
    yaw_rad: float
    length_m: float
    width_m: float
    z_min_m: float
    z_max_m: float


@dataclass(frozen=True)
class Paint:
    """A painted rectangle on the ground (map frame): centre, yaw, length, width."""

    cx: float
    cy: float
    yaw_rad: float
    length_m: float
    width_m: float

    def contains(self, xy: FloatArray) -> np.ndarray:
        """(N,) bool: points inside the rectangle."""
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        d = xy - np.array([self.cx, self.cy])
        u, v = d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c
        return np.asarray((np.abs(u) <= self.length_m / 2) & (np.abs(v) <= self.width_m / 2))


BASE_T_SENSOR = SE3(np.eye(3), np.array([1.0, 0.0, 1.8]))


def ray_cast(
    map_T_sensor: SE3,
    boxes: list[Box] = (),  # type: ignore[assignment]
    paint: list[Paint] = (),  # type: ignore[assignment]
    n_beams: int = 32,
    n_azimuth: int = 1024,
    fov_deg: tuple[float, float] = (-25.0, 15.0),
    slope: float = 0.0,
    max_range_m: float = 120.0,
    asphalt: float = 0.08,
    paint_intensity: float = 0.85,
    box_intensity: float = 0.35,
    scale: float = 255.0,
) -> tuple[FloatArray, FloatArray]:
    """(N, 3) points in the sensor frame and (N,) intensities of one sweep."""
    elev = np.radians(np.linspace(fov_deg[0], fov_deg[1], n_beams))
    az = np.linspace(-math.pi, math.pi, n_azimuth, endpoint=False)
    ee, aa = np.meshgrid(elev, az, indexing="ij")
    d_s = np.stack([np.cos(ee) * np.cos(aa), np.cos(ee) * np.sin(aa), np.sin(ee)], axis=-1).reshape(-1, 3)
    d = d_s @ map_T_sensor.rotation.T
    o = map_T_sensor.translation
    t = np.full(d.shape[0], np.inf)
    kind = np.zeros(d.shape[0], np.int8)  # 0 none, 1 ground, 2 box
    denom = d[:, 2] - slope * d[:, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        tg = (slope * o[0] - o[2]) / denom
    ok = np.isfinite(tg) & (tg > 0)
    t[ok], kind[ok] = tg[ok], 1
    for b in boxes:
        c, s = math.cos(b.yaw_rad), math.sin(b.yaw_rad)
        rot = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # map -> box
        ob = rot @ (o - np.array([b.cx, b.cy, 0.0]))
        db = d @ rot.T
        lo = np.array([-b.length_m / 2, -b.width_m / 2, b.z_min_m])
        hi = np.array([b.length_m / 2, b.width_m / 2, b.z_max_m])
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (lo - ob) / db, (hi - ob) / db
        tmin = np.nanmax(np.minimum(t1, t2), axis=1)
        tmax = np.nanmin(np.maximum(t1, t2), axis=1)
        hit = (tmax >= tmin) & (tmin > 0) & (tmin < t)
        t[hit], kind[hit] = tmin[hit], 2
    keep = np.isfinite(t) & (t < max_range_m)
    p_map = o + d[keep] * t[keep, None]
    inten = np.where(kind[keep] == 2, box_intensity, asphalt)
    ground = kind[keep] == 1
    for pr in paint:
        inside = ground & pr.contains(p_map[:, :2])
        inten[inside] = paint_intensity
    p_sensor = (p_map - o) @ map_T_sensor.rotation
    return p_sensor, inten * scale


def make_frame(
    stamp_ns: int,
    ego: SE2,
    boxes: list[Box] = (),  # type: ignore[assignment]
    paint: list[Paint] = (),  # type: ignore[assignment]
    tracks: TrackedObjects | None = None,
    ground: dict[str, GroundLayer] | None = None,
    scale: float = 255.0,
    **cast: float | int | tuple[float, float],
) -> SensorFrame:
    """A SensorFrame with the ego at ``ego`` (map frame) and a ray-cast sweep of the scene."""
    map_T_base = SE3.from_se2(ego)
    map_T_sensor = map_T_base.compose(BASE_T_SENSOR)
    pts, inten = ray_cast(map_T_sensor, list(boxes), list(paint), scale=scale, **cast)  # type: ignore[arg-type]
    sweep = LidarSweep(stamp_ns, "lidar", pts.astype(np.float32), inten.astype(np.float32), intensity_scale=scale)
    return SensorFrame(stamp_ns, sweep, map_T_base, BASE_T_SENSOR, tracks, ground or {})


def tracks_of(
    stamp_ns: int, ids: list[int], xy: FloatArray, vel: FloatArray, size_m: tuple[float, float] = (4.5, 1.8)
) -> TrackedObjects:
    """Map-frame TrackedObjects with yaw along the velocity."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    vel = np.asarray(vel, dtype=np.float64).reshape(-1, 2)
    n = xy.shape[0]
    return TrackedObjects(
        stamp_ns,
        "map",
        np.asarray(ids, np.int64),
        np.ones(n, np.uint8),
        xy,
        np.arctan2(vel[:, 1], vel[:, 0]),
        vel,
        np.tile(np.asarray(size_m, dtype=np.float64), (n, 1)),
    )
