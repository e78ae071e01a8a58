"""Lidar integration: local ground surface, occupancy log-odds with free space, ground intensity, elevation.

Per sweep, all vectorized, in two halves. ``prepare_sweep`` needs only the sweep and its pose (no accumulator
state), so the replay process can run it (``Fuser.prepare_frame``); ``LidarIntegrator.integrate`` applies its
result to the accumulator, and prepares the sweep itself when that was not done elsewhere. Either way the
result is the same.

Prepare:

1. points -> map frame -> cells of a window around the sensor's cell (points more than the accumulator's size
   from the sensor, or within ``min_range_m`` of it, or far below the wheels are dropped);
2. ground: the minimum z per coarse tile (``tile_cells`` cells square), holes filled from neighbours, clipped
   from above by the neighbours' minimum + ``max_step_m`` (a car roof is not ground) and from below by the
   neighbours' median - ``max_step_m`` (a lone low outlier is not ground), smoothed, and interpolated
   bilinearly between tile centres to each point's cell: a surface that follows slopes and kerbs, not a flat
   plane; each point's height above it is ``h``.

Apply:

3. ground returns ``h < ground_max_m``; obstacles ``obstacle_min_m < h < obstacle_max_m``; points outside the
   accumulator are dropped (but still bound the free space of 4);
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
from mapcheck.grid.spec import WorldGrid
from mapcheck.logs.types import SensorFrame
from mapcheck.typing import AnyArray, Float32Array, FloatArray, Int32Array, IntArray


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


@dataclass(frozen=True)
class SweepPrep:
    """The part of a sweep's integration that needs only the sweep and its pose, not the accumulator.

    Cells are those of ``window``, a WorldGrid of twice the accumulator's size centred on the sensor's cell, so
    a prep made in the replay process fits whatever window the accumulator has moved to (both lie on the
    global cell lattice): ``rows``/``cols`` (N,) int32 of the kept points, ``h`` (N,) their height above the
    sweep's ground surface, ``intensity`` (N,) raw; ``free_poly_px`` (K, 2) the star polygon of free space
    (step 4) around the sensor, in ``window``'s pixels.
    """

    params: LidarParams
    window: WorldGrid
    rows: Int32Array
    cols: Int32Array
    h: Float32Array
    intensity: Float32Array
    free_poly_px: FloatArray


def prepare_sweep(frame: SensorFrame, p: LidarParams, resolution_m: float, reach_cells: int) -> SweepPrep | None:
    """Steps 1-2 of the module doc for one sweep, free of accumulator state (None: no usable point).

    Points farther than ``reach_cells`` cells from the sensor along either axis cannot fall into an accumulator
    of that size around the sensor and are dropped.
    """
    pts = frame.sweep.points_sensor
    if pts.shape[0] == 0:
        return None
    map_T_sensor = frame.map_T_base.compose(frame.base_T_sensor)
    t = map_T_sensor.translation
    window = WorldGrid(resolution_m, 2 * reach_cells).centred_on(t[:2])
    t_local = t.copy()
    t_local[:2] -= window.corner_m
    sx, sy = float(t_local[0]), float(t_local[1])
    rot = map_T_sensor.rotation.astype(np.float32)
    xyz = rot @ np.ascontiguousarray(pts, dtype=np.float32).T + t_local.astype(np.float32)[:, None]
    x, y, z = xyz[0], xyz[1], xyz[2]
    dx, dy = x - np.float32(sx), y - np.float32(sy)
    r2 = dx * dx + dy * dy
    rows, cols, near = window.local_to_index(x, y)
    ego_z = float(frame.map_T_base.translation[2])
    # Within reach, beyond the ego body, and not far below the wheels (noise; also drops NaN z).
    keep = np.flatnonzero(near & (r2 > np.float32(p.min_range_m**2)) & (z > np.float32(ego_z - 5.0)))
    if keep.shape[0] == 0:
        return None
    intensity = np.asarray(frame.sweep.intensity, dtype=np.float32)
    if keep.shape[0] < rows.shape[0]:  # most sweeps keep every point: no gather then
        rows, cols, z, dx, dy, intensity = rows[keep], cols[keep], z[keep], dx[keep], dy[keep], intensity[keep]
    h = z - _ground_at_points(p, rows, cols, z, ego_z)
    poly = _free_polygon(p, resolution_m, (sx, sy), h, dx, dy, _is_obstacle(p, h))
    return SweepPrep(p, window, rows, cols, h, intensity, poly)


def _is_obstacle(p: LidarParams, h: AnyArray) -> AnyArray:
    return np.asarray((h > p.obstacle_min_m) & (h < p.obstacle_max_m))


def _ground_at_points(p: LidarParams, rows: AnyArray, cols: AnyArray, z: AnyArray, ego_z: float) -> AnyArray:
    """(N,) ground height (z) under each point: coarse-tile minima, slope-limited and smoothed, then bilinear.

    ``rows``/``cols`` are non-negative cells; only the tiles' bounding box is rastered.
    """
    tr, tc = rows // p.tile_cells, cols // p.tile_cells
    r0, c0 = int(tr.min()), int(tc.min())
    n_r, n_c = int(tr.max()) - r0 + 1, int(tc.max()) - c0 + 1
    tmin = np.full(n_r * n_c, np.inf, dtype=np.float32)
    np.minimum.at(tmin, (tr - r0) * n_c + (tc - c0), z)
    gt: AnyArray = tmin.reshape(n_r, n_c)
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
    gt = np.ascontiguousarray(cv2.blur(gt, (3, 3), borderType=cv2.BORDER_REPLICATE))
    # Bilinear between tile centres at each point's cell centre (what resizing the tiles to cells would give).
    n = rows.shape[0]
    width = 1024  # remap needs maps under 32767 per side
    m = -(-n // width) * width
    scale = np.float32(1.0 / p.tile_cells)
    mx = np.zeros(m, np.float32)
    my = np.zeros(m, np.float32)
    mx[:n] = (cols - c0 * p.tile_cells + np.float32(0.5)) * scale - np.float32(0.5)
    my[:n] = (rows - r0 * p.tile_cells + np.float32(0.5)) * scale - np.float32(0.5)
    out = cv2.remap(gt, mx.reshape(-1, width), my.reshape(-1, width), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    return np.asarray(out.ravel()[:n])


def _free_polygon(
    p: LidarParams, resolution_m: float, sensor_local: tuple[float, float], h: AnyArray, dx: AnyArray,
    dy: AnyArray, is_obst: AnyArray,
) -> FloatArray:
    """(K, 2) star polygon of free space around the sensor at ``sensor_local``, in pixels of its window.

    Per azimuth bin: the nearest obstacle less a cell, else the farthest ground or obstacle return.
    """
    k = p.n_azimuth
    sel = np.flatnonzero((h < p.ground_max_m) | is_obst)
    dx, dy = dx[sel], dy[sel]
    az = np.arctan2(dy, dx)
    b = ((az + np.float32(math.pi)) * np.float32(k / (2 * math.pi))).astype(np.int32) % k
    r = np.sqrt(dx * dx + dy * dy)
    far = np.zeros(k, np.float32)
    np.maximum.at(far, b, r)
    near = np.full(k, np.inf, np.float32)
    ob = is_obst[sel]
    np.minimum.at(near, b[ob], r[ob])
    free_r = np.where(np.isfinite(near), np.maximum(near - np.float32(resolution_m), 0.0), far)
    # One vertex per bin centre, in pixels (x = col, y = row, centres at integers).
    theta = (np.arange(k) + 0.5) * (2 * math.pi / k) - math.pi
    radius = free_r / resolution_m
    sx, sy = sensor_local
    return np.column_stack([sx / resolution_m - 0.5 + radius * np.cos(theta),
                            sy / resolution_m - 0.5 + radius * np.sin(theta)])


class LidarIntegrator:
    """Integrates sweeps into the lidar layers of a WorldLayers; keeps per-sensor intensity references."""

    def __init__(self, params: LidarParams) -> None:
        self.p = params
        self._intensity_ref: dict[str, float] = {}

    def prepare(self, frame: SensorFrame, world: WorldLayers) -> SweepPrep | None:
        """The accumulator-free part of ``integrate`` (stateless: any process may run it)."""
        return prepare_sweep(frame, self.p, world.grid.resolution_m, world.grid.size)

    def integrate(self, world: WorldLayers, frame: SensorFrame, prep: SweepPrep | None = None) -> SweepResult:
        """Fuse ``frame.sweep`` into ``world``; returns the obstacle cells of this sweep.

        ``prep`` is the frame's ``prepare`` result when another process made it (made here when None or when
        it was made with other parameters).
        """
        p, g = self.p, world.grid
        size = g.size
        empty = SweepResult(np.zeros(0, np.int64), 0, 0, 0)
        if prep is None or (prep.params, prep.window.resolution_m, prep.window.size) != (p, g.resolution_m, 2 * size):
            prep = self.prepare(frame, world)
        if prep is None:
            return empty
        off_c, off_r = prep.window.origin_i - g.origin_i, prep.window.origin_j - g.origin_j
        h, intensity = prep.h, prep.intensity
        is_obst = _is_obstacle(p, h)
        poly = prep.free_poly_px + np.array([off_c, off_r], np.float64)
        rows, cols = prep.rows + np.int32(off_r), prep.cols + np.int32(off_c)
        n = np.uint32(size)
        inside = (cols.view(np.uint32) < n) & (rows.view(np.uint32) < n)  # negatives wrap to huge values
        if not inside.all():
            keep = np.flatnonzero(inside)
            if keep.shape[0] == 0:
                return empty
            rows, cols, h, intensity, is_obst = rows[keep], cols[keep], h[keep], intensity[keep], is_obst[keep]
        flat = rows.astype(np.int64) * size + cols
        is_ground = h < p.ground_max_m
        obst = np.flatnonzero(is_obst)
        obst_cells = flat[obst]  # may repeat: every use below is idempotent per cell
        self._occupancy(world, poly, obst_cells, rows[obst], cols[obst])
        gnd = np.flatnonzero(is_ground)
        self._intensity(world, frame.sweep.frame_id, flat[gnd], intensity[gnd])
        self._elevation(world, flat, h)
        return SweepResult(obst_cells, int(flat.shape[0]), int(gnd.shape[0]), int(obst.shape[0]))

    def _occupancy(
        self, world: WorldLayers, poly: FloatArray, obst_cells: AnyArray, obst_rows: AnyArray, obst_cols: AnyArray
    ) -> None:
        """Free cells of the star polygon add ``miss_logodds``, cells holding an obstacle ``hit_logodds``."""
        p, g = self.p, world.grid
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
