"""Lidar integration: local ground surface, occupancy log-odds with free space, ground intensity, elevation.

Per sweep, all vectorized:

1. points -> map frame -> accumulator cells (points outside the accumulator or within ``min_range_m`` of the
   sensor are dropped);
2. ground: the minimum z per coarse tile (``tile_cells`` cells square), holes filled from neighbours, clipped
   from above by the neighbours' minimum + ``max_step_m`` (a car roof is not ground) and from below by the
   neighbours' median - ``max_step_m`` (a lone low outlier is not ground), smoothed, and interpolated back to
   cells: a surface that follows slopes and kerbs, not a flat plane;
3. height above ground ``h``: ground returns ``h < ground_max_m``; obstacles ``obstacle_min_m < h < obstacle_max_m``;
4. occupancy: per azimuth bin (``n_azimuth`` bins around the sensor) the free range is the nearest obstacle
   (minus one cell) or else the farthest ground/obstacle return; the star polygon of free ranges is filled in
   the accumulator (the polar equivalent of ray casting every beam), free cells add ``miss_logodds`` and cells
   holding an obstacle add ``hit_logodds`` (once per sweep each); log-odds are clamped;
5. intensity of ground returns divided by ``intensity_gain`` x the sweep's median ground intensity (smoothed over
   sweeps per sensor), clipped to 0..1, accumulated as a running mean per cell;
6. elevation: the highest return per cell, as height above ground clipped to 0..``elevation_max_m``; the latest
   sweep that saw a cell wins.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from mapcheck.grid.accumulator import WorldLayers
from mapcheck.logs.types import SensorFrame
from mapcheck.typing import AnyArray, IntArray


@dataclass(frozen=True)
class LidarParams:
    """Tunable constants of the lidar layers (metres, log-odds)."""

    hit_logodds: float = 0.85
    miss_logodds: float = -0.4
    logodds_min: float = -2.0
    logodds_max: float = 3.5
    tile_cells: int = 8
    max_step_m: float = 0.3
    ground_max_m: float = 0.15
    obstacle_min_m: float = 0.3
    obstacle_max_m: float = 3.0
    elevation_max_m: float = 3.0
    min_range_m: float = 1.0
    n_azimuth: int = 720
    intensity_gain: float = 8.0
    intensity_ema: float = 0.2


@dataclass(frozen=True)
class SweepResult:
    """What one sweep left behind: flat accumulator indices of obstacle cells (repeating) and point counts."""

    obstacle_cells: IntArray
    n_used: int
    n_ground: int
    n_obstacle: int


LIDAR_LAYERS: dict[str, tuple[float, type[np.generic]]] = {
    "logodds": (0.0, np.float32),
    "intensity_sum": (0.0, np.float32),
    "intensity_count": (0.0, np.float32),
    "elevation_m": (0.0, np.float32),
}


class LidarIntegrator:
    """Integrates sweeps into the lidar layers of a WorldLayers; keeps per-sensor intensity references."""

    def __init__(self, params: LidarParams) -> None:
        self.p = params
        self._intensity_ref: dict[str, float] = {}

    def integrate(self, world: WorldLayers, frame: SensorFrame) -> SweepResult:
        """Fuse ``frame.sweep`` into ``world``; returns the obstacle cells of this sweep."""
        p, g = self.p, world.grid
        size = g.size
        pts = frame.sweep.points_sensor
        empty = SweepResult(np.zeros(0, np.int64), 0, 0, 0)
        if pts.shape[0] == 0:
            return empty
        map_T_sensor = frame.map_T_base.compose(frame.base_T_sensor)
        rot = map_T_sensor.rotation.astype(np.float32)
        t_local = map_T_sensor.translation.copy()
        t_local[:2] -= g.corner_m
        sx, sy = float(t_local[0]), float(t_local[1])
        xyz = rot @ np.ascontiguousarray(pts, dtype=np.float32).T + t_local.astype(np.float32)[:, None]
        x, y, z = xyz[0], xyz[1], xyz[2]
        dx, dy = x - np.float32(sx), y - np.float32(sy)
        r2 = dx * dx + dy * dy
        rows, cols, inside = g.local_to_index(x, y)
        ego_z = float(frame.map_T_base.translation[2])
        # Inside the accumulator, beyond the ego body, and not far below the wheels (noise; also drops NaN z).
        keep = np.flatnonzero(inside & (r2 > np.float32(p.min_range_m**2)) & (z > np.float32(ego_z - 5.0)))
        if keep.shape[0] == 0:
            return empty
        rows, cols, z, dx, dy, r2 = rows[keep], cols[keep], z[keep], dx[keep], dy[keep], r2[keep]
        intensity = np.asarray(frame.sweep.intensity, dtype=np.float32)[keep]
        flat = rows.astype(np.int64) * size + cols

        ground = self._ground_surface(rows, cols, z, size, ego_z)
        h = z - ground.ravel()[flat]
        is_ground = h < p.ground_max_m
        is_obst = (h > p.obstacle_min_m) & (h < p.obstacle_max_m)
        obst = np.flatnonzero(is_obst)

        obst_cells = flat[obst]  # may repeat: every use below is idempotent per cell
        self._occupancy(world, dx, dy, r2, is_ground | is_obst, is_obst, obst_cells, rows[obst], cols[obst], sx, sy)
        gnd = np.flatnonzero(is_ground)
        self._intensity(world, frame.sweep.frame_id, flat[gnd], intensity[gnd])
        self._elevation(world, flat, h)
        return SweepResult(obst_cells, int(flat.shape[0]), int(gnd.shape[0]), int(obst.shape[0]))

    def _ground_surface(self, rows: AnyArray, cols: AnyArray, z: AnyArray, size: int, ego_z: float) -> AnyArray:
        """(size, size) float32 ground height (local z) from coarse-tile minima, slope-limited and smoothed."""
        p = self.p
        n_t = math.ceil(size / p.tile_cells)
        tile = (rows // p.tile_cells) * n_t + (cols // p.tile_cells)
        tmin = np.full(n_t * n_t, np.inf, dtype=np.float32)
        np.minimum.at(tmin, tile, z)
        gt: AnyArray = tmin.reshape(n_t, n_t)
        seen = np.isfinite(gt)
        if not seen.any():
            return np.full((size, size), ego_z, dtype=np.float32)
        kernel = np.ones((3, 3), np.uint8)
        for _ in range(3):  # grow observed tiles into holes: 3 rings, as far as the 3x3 filters below reach
            holes = ~np.isfinite(gt)
            if not holes.any():
                break
            gt = np.where(holes, cv2.erode(gt, kernel, borderType=cv2.BORDER_REPLICATE), gt)
        gt = np.where(np.isfinite(gt), gt, np.float32(ego_z)).astype(np.float32)
        step = np.float32(p.max_step_m)
        for _ in range(2):
            gt = np.minimum(gt, cv2.erode(gt, kernel, borderType=cv2.BORDER_REPLICATE) + step)
            gt = np.maximum(gt, cv2.medianBlur(gt, 3) - step)
        gt = cv2.blur(gt, (3, 3), borderType=cv2.BORDER_REPLICATE)
        full = cv2.resize(gt, (n_t * p.tile_cells, n_t * p.tile_cells), interpolation=cv2.INTER_LINEAR)
        return np.asarray(full[:size, :size])

    def _occupancy(
        self,
        world: WorldLayers,
        dx: AnyArray,
        dy: AnyArray,
        r2: AnyArray,
        solid: AnyArray,
        is_obst: AnyArray,
        obst_cells: AnyArray,
        obst_rows: AnyArray,
        obst_cols: AnyArray,
        sx: float,
        sy: float,
    ) -> None:
        p, g = self.p, world.grid
        k = p.n_azimuth
        sel = np.flatnonzero(solid)
        az = np.arctan2(dy[sel], dx[sel])
        b = ((az + np.float32(math.pi)) * np.float32(k / (2 * math.pi))).astype(np.int32) % k
        r = np.sqrt(r2[sel])
        far = np.zeros(k, np.float32)
        np.maximum.at(far, b, r)
        near = np.full(k, np.inf, np.float32)
        ob = is_obst[sel]
        np.minimum.at(near, b[ob], r[ob])
        free_r = np.where(np.isfinite(near), np.maximum(near - np.float32(g.resolution_m), 0.0), far)
        # One vertex per bin centre, in accumulator pixels (x = col, y = row, centres at integers).
        theta = (np.arange(k) + 0.5) * (2 * math.pi / k) - math.pi
        radius = free_r / g.resolution_m
        poly = np.column_stack([sx / g.resolution_m - 0.5 + radius * np.cos(theta),
                                sy / g.resolution_m - 0.5 + radius * np.sin(theta)])
        u0, v0 = (max(0, int(math.floor(v)) - 1) for v in poly.min(axis=0))
        u1, v1 = (min(g.size, int(math.ceil(v)) + 2) for v in poly.max(axis=0))
        lo = world.layers["logodds"]
        if u0 < u1 and v0 < v1:
            shift = 4
            poly_i = np.round((poly - [u0, v0]) * (1 << shift)).astype(np.int32).reshape(-1, 1, 2)
            free = np.zeros((v1 - v0, u1 - u0), np.uint8)
            cv2.fillPoly(free, [poly_i], 1, lineType=cv2.LINE_8, shift=shift)
            rows, cols = obst_rows - v0, obst_cols - u0
            inside = (rows >= 0) & (rows < v1 - v0) & (cols >= 0) & (cols < u1 - u0)
            free[rows[inside], cols[inside]] = 0  # a cell with a return is not free
            roi = lo[v0:v1, u0:u1]  # a view: OpenCV writes through it (and is far faster than numpy's where=)
            cv2.add(roi, p.miss_logodds, dst=roi, mask=free)
            cv2.max(roi, p.logodds_min, dst=roi)
        flat_lo = lo.ravel()
        flat_lo[obst_cells] += np.float32(p.hit_logodds)  # buffered: a repeated cell is added once
        flat_lo[obst_cells] = np.minimum(flat_lo[obst_cells], np.float32(p.logodds_max))

    def _intensity(self, world: WorldLayers, frame_id: str, cells: AnyArray, value: AnyArray) -> None:
        if cells.shape[0] == 0:
            return
        sample = value[:: max(1, value.shape[0] // 4096)]  # a deterministic subsample is plenty for a median
        pos = sample[sample > 0]
        if pos.shape[0] == 0:
            return
        med = float(np.partition(pos, pos.shape[0] // 2)[pos.shape[0] // 2])  # the (upper) median; np.median is slower
        prev = self._intensity_ref.get(frame_id)
        ref = med if prev is None else (1 - self.p.intensity_ema) * prev + self.p.intensity_ema * med
        self._intensity_ref[frame_id] = ref
        v = np.clip(value * np.float32(1.0 / (self.p.intensity_gain * ref)), 0.0, 1.0)
        np.add.at(world.layers["intensity_sum"].ravel(), cells, v)
        np.add.at(world.layers["intensity_count"].ravel(), cells, np.float32(1.0))

    def _elevation(self, world: WorldLayers, flat: AnyArray, h: AnyArray) -> None:
        el = world.layers["elevation_m"].ravel()
        el[flat] = 0.0  # cells this sweep saw forget older sweeps: the latest sweep wins
        np.maximum.at(el, flat, np.clip(h, 0.0, self.p.elevation_max_m))
