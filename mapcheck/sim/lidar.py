"""A spinning multi-beam lidar: vectorized ray casting against the Scene's ground raster, boxes and cylinders.

Rays fan out on a (beam, azimuth column) lattice; each ray returns the nearest of three hits: the ground (analytic
plane refined by fixed-point iteration on the height raster), oriented boxes (slab test) and vertical cylinders
(circle test plus top cap). Only (ray, object) pairs whose azimuth and elevation windows overlap are tested, so
the cost grows with what the sensor sees, not with the world's size. Point density over range follows from the
beam geometry alone: ground rings lie at ``h / tan(-elevation)`` and neighbouring columns are ``r * d_azimuth``
apart. ``LidarConfig.realism = "calibrated"`` adds what real sensors do (``mapcheck.sim.lidar_realism``);
``LIDAR_PROFILES`` names real beam tables with it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from mapcheck.errors import ConfigError
from mapcheck.geo import SE3
from mapcheck.logs.types import LidarSweep
from mapcheck.sim.lidar_realism import HDL64_DEG, PANDAR128_DEG, REALISM_MODES, VLP32C_DEG, Realism
from mapcheck.sim.scene import PAINT_REFLECTIVITY, REFLECTIVITY, Material, Scene
from mapcheck.typing import BoolArray, FloatArray, IntArray

_REFL_TABLE = np.zeros(256)
for _m, _r in REFLECTIVITY.items():
    _REFL_TABLE[int(_m)] = _r
_GROUND, _BOX, _CYL = 0, 1, 2
_EPS = 1e-9


@dataclass(frozen=True)
class LidarConfig:
    """Beam geometry, mounting and noise of the simulated lidar (sensor frame: x forward, y left, z up)."""

    beams: int = 32
    elevation_min_deg: float = -25.0
    elevation_max_deg: float = 15.0
    azimuth_resolution_deg: float = 0.3
    max_range_m: float = 100.0
    min_range_m: float = 0.8
    range_noise_m: float = 0.02
    dropout: float = 0.01  # random loss per ray
    weak_signal: float = 0.004  # reflectivity * incidence / (r / 50 m)^2 at which half of the returns are lost
    intensity_scale: float = 255.0
    mount_xyz_m: tuple[float, float, float] = (1.0, 0.0, 1.9)  # base_link -> lidar, on the roof
    elevations_deg: tuple[float, ...] | None = None  # an explicit beam table (ascending, ``beams`` long)
    realism: str = "ideal"  # "ideal" | "calibrated" (mapcheck.sim.lidar_realism)
    seed: int = 0  # calibrated: the sensor's per-laser calibration and the drive's paint contrast
    texture_seed: int = 0  # calibrated: the ground textures (fixed to the map frame)

    def __post_init__(self) -> None:
        if self.beams < 2 or self.beams > 256:
            raise ConfigError(f"lidar beams must be 2..256, got {self.beams}", hint="use 32, 64 or 128")
        if not self.elevation_min_deg < self.elevation_max_deg:
            raise ConfigError("lidar elevation_min_deg must be below elevation_max_deg")
        if self.elevations_deg is not None:
            e = np.asarray(self.elevations_deg, dtype=np.float64)
            if e.size != self.beams or not np.all(np.diff(e) > 0) or not np.all(np.abs(e) < 90.0):
                raise ConfigError(f"lidar elevations_deg must be {self.beams} ascending angles within +-90 deg")
        if self.realism not in REALISM_MODES:
            raise ConfigError(f"lidar realism {self.realism!r} is unknown", hint=f"use {' or '.join(REALISM_MODES)}")
        if not 0.01 <= self.azimuth_resolution_deg <= 5.0:
            raise ConfigError(f"lidar azimuth resolution {self.azimuth_resolution_deg} deg is outside 0.01..5")
        if not 0 < self.min_range_m < self.max_range_m:
            raise ConfigError("lidar needs 0 < min_range_m < max_range_m")

    @property
    def n_azimuth(self) -> int:
        """Columns per revolution."""
        return int(round(360.0 / self.azimuth_resolution_deg))

    @property
    def elevations_rad(self) -> FloatArray:
        """(beams,) beam elevations, ascending (ring 0 is the lowest beam)."""
        if self.elevations_deg is not None:
            return np.radians(np.asarray(self.elevations_deg, dtype=np.float64))
        return np.radians(np.linspace(self.elevation_min_deg, self.elevation_max_deg, self.beams))

    @property
    def azimuths_rad(self) -> FloatArray:
        """(n_azimuth,) column azimuths from 0 (forward) counter-clockwise."""
        return np.arange(self.n_azimuth, dtype=np.float64) * (2 * math.pi / self.n_azimuth)

    @property
    def base_T_sensor(self) -> SE3:
        """The extrinsic published in /tf_static (base_link -> lidar)."""
        return SE3(np.eye(3), np.array(self.mount_xyz_m, dtype=np.float64))


def _profiles() -> dict[str, LidarConfig]:
    out = {f"even-{b}": LidarConfig(beams=b) for b in (32, 64, 128)}
    for name, table in (("vlp32c", VLP32C_DEG), ("hdl64", HDL64_DEG), ("pandar128", PANDAR128_DEG)):
        out[name] = LidarConfig(beams=len(table), elevations_deg=table, realism="calibrated")
        out[f"{name}-ideal"] = LidarConfig(beams=len(table), elevations_deg=table)
    return out


# even-N: the default model (N beams over -25..+15 deg); vlp32c, hdl64, pandar128: calibrated, with -ideal twins
LIDAR_PROFILES: dict[str, LidarConfig] = _profiles()


@dataclass(frozen=True)
class LidarResult:
    """One simulated sweep plus what the simulator needs to know about it."""

    sweep: LidarSweep
    dynamic_hits: IntArray  # (M,) returns per dynamic box (tracking uses it as a visibility test)
    points_map: FloatArray  # (N, 3) the same points in the map frame (true pose), for tests and debugging
    material: IntArray  # (N,) Material of each return


@dataclass
class Obstacles:
    """Boxes (N, 8) and cylinders (M, 5) in the Scene's row format, with cached centres for culling."""

    boxes: FloatArray
    cylinders: FloatArray
    _box_radius: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.boxes = np.asarray(self.boxes, dtype=np.float64).reshape(-1, 8)
        self.cylinders = np.asarray(self.cylinders, dtype=np.float64).reshape(-1, 5)
        self._box_radius = 0.5 * np.hypot(self.boxes[:, 3], self.boxes[:, 4])

    def near_boxes(self, xy_m: FloatArray, radius_m: float) -> IntArray:
        """Indices of boxes whose footprint comes within ``radius_m`` of a point."""
        d = np.hypot(self.boxes[:, 0] - xy_m[0], self.boxes[:, 1] - xy_m[1]) - self._box_radius
        return np.flatnonzero(d < radius_m)

    def near_cylinders(self, xy_m: FloatArray, radius_m: float) -> IntArray:
        """Indices of cylinders within ``radius_m`` of a point."""
        c = self.cylinders
        d = np.hypot(c[:, 0] - xy_m[0], c[:, 1] - xy_m[1]) - c[:, 2]
        return np.flatnonzero(d < radius_m)


def ground_height(scene: Scene, xy_m: FloatArray, default_m: float = 0.0) -> tuple[FloatArray, BoolArray]:
    """Ground z under (N, 2) points and whether each lies inside the raster."""
    rows, cols, inside = scene.cell_of(xy_m)
    z = np.full(len(rows), default_m)
    z[inside] = scene.ground_z_m[rows[inside], cols[inside]]
    return z, inside


def azimuth_windows(
    center_xy: FloatArray, radius: FloatArray, origin: FloatArray, n_az: int
) -> tuple[IntArray, IntArray]:
    """Per object (centre, bounding radius) the first azimuth column and the number of columns it can cover."""
    az_res = 2 * math.pi / n_az
    dx, dy = center_xy[:, 0] - origin[0], center_xy[:, 1] - origin[1]
    dist = np.hypot(dx, dy)
    inside = dist <= radius + 0.05
    half = np.where(inside, math.pi, np.arcsin(np.clip(radius / np.maximum(dist, _EPS), 0.0, 1.0)))
    az = np.arctan2(dy, dx) % (2 * math.pi)
    a0 = np.floor((az - half) / az_res).astype(np.int64)
    a1 = np.ceil((az + half) / az_res).astype(np.int64)
    ncol = np.where(inside, n_az, np.minimum(a1 - a0 + 1, n_az))
    return np.where(inside, 0, a0 % n_az), ncol


def _expand(start: IntArray, count: IntArray, modulo: int | None = None) -> tuple[IntArray, IntArray]:
    """(owner index, value) pairs for runs ``start .. start + count - 1`` (wrapped by ``modulo``)."""
    total = int(count.sum())
    owner = np.repeat(np.arange(len(count)), count)
    first = np.cumsum(count) - count
    value = np.repeat(start, count) + (np.arange(total) - np.repeat(first, count))
    return owner, value if modulo is None else value % modulo


@dataclass(frozen=True)
class Spans:
    """Horizontal ray spans of (object, azimuth column) pairs.

    Object ``obj`` is crossed by column ``col`` from ``s_in`` to ``s_out`` metres of horizontal distance from the
    sensor; ``cos_h`` is |cos| of the incidence on the entered side face.
    """

    obj: IntArray
    col: IntArray
    s_in: FloatArray
    s_out: FloatArray
    cos_h: FloatArray


def box_spans(origin: FloatArray, boxes: FloatArray, n_az: int) -> Spans:
    """2-D slab test of every azimuth column against the footprints of (N, 8) boxes."""
    a0, nc = azimuth_windows(boxes[:, :2], 0.5 * np.hypot(boxes[:, 3], boxes[:, 4]), origin, n_az)
    obj, col = _expand(a0, nc, n_az)
    az = col * (2 * math.pi / n_az)
    b = boxes[obj]
    c, s = np.cos(b[:, 2]), np.sin(b[:, 2])
    ox, oy = origin[0] - b[:, 0], origin[1] - b[:, 1]
    ux, uy = np.cos(az), np.sin(az)
    lx, ly = c * ox + s * oy, -s * ox + c * oy
    dx, dy = c * ux + s * uy, -s * ux + c * uy
    dx = np.where(np.abs(dx) < _EPS, _EPS, dx)
    dy = np.where(np.abs(dy) < _EPS, _EPS, dy)
    hx, hy = 0.5 * b[:, 3], 0.5 * b[:, 4]
    tx1, tx2 = (-hx - lx) / dx, (hx - lx) / dx
    ty1, ty2 = (-hy - ly) / dy, (hy - ly) / dy
    txn, tyn = np.minimum(tx1, tx2), np.minimum(ty1, ty2)
    s_near = np.maximum(txn, tyn)
    s_far = np.minimum(np.maximum(tx1, tx2), np.maximum(ty1, ty2))
    cos_h = np.where(txn >= tyn, np.abs(dx), np.abs(dy))
    hit = (s_near <= s_far) & (s_far > 0)
    return Spans(obj[hit], col[hit], np.maximum(s_near[hit], 1e-3), s_far[hit], cos_h[hit])


def cylinder_spans(origin: FloatArray, cyl: FloatArray, n_az: int) -> Spans:
    """2-D circle test of every azimuth column against (M, 5) vertical cylinders."""
    a0, nc = azimuth_windows(cyl[:, :2], cyl[:, 2], origin, n_az)
    obj, col = _expand(a0, nc, n_az)
    az = col * (2 * math.pi / n_az)
    cy = cyl[obj]
    ux, uy = np.cos(az), np.sin(az)
    px, py = origin[0] - cy[:, 0], origin[1] - cy[:, 1]
    b = px * ux + py * uy
    disc = b * b - (px * px + py * py - cy[:, 2] ** 2)
    sq = np.sqrt(np.maximum(disc, 0.0))
    s_near, s_far = -b - sq, -b + sq
    hit = (disc > 0) & (s_far > 0)
    nx, ny = (px + s_near * ux) / cy[:, 2], (py + s_near * uy) / cy[:, 2]
    cos_h = np.abs(nx * ux + ny * uy)
    return Spans(obj[hit], col[hit], np.maximum(s_near[hit], 1e-3), s_far[hit], cos_h[hit])


def beam_hits(spans: Spans, z_lo: FloatArray, z_hi: FloatArray, origin_z: float, elevations: FloatArray,
              n_az: int) -> tuple[IntArray, IntArray, FloatArray, FloatArray]:
    """Lift horizontal spans to 3-D rays: (object, ray, range t, |cos incidence|) for every beam that enters.

    A beam with slope k = tan(elevation) enters the object's [z_lo, z_hi] slab inside the span iff
    k lies between the slopes to the span's bottom and top edges, so only hitting beams are expanded.
    """
    tan_e = np.tan(elevations)
    dz_lo, dz_hi = z_lo[spans.obj] - origin_z, z_hi[spans.obj] - origin_z
    k_lo = np.minimum(dz_lo / spans.s_in, dz_lo / spans.s_out)
    k_hi = np.maximum(dz_hi / spans.s_in, dz_hi / spans.s_out)
    b0 = np.searchsorted(tan_e, k_lo, side="left")
    nb = np.maximum(np.searchsorted(tan_e, k_hi, side="right") - b0, 0)
    pair, beam = _expand(b0, nb)
    k = tan_e[beam]
    s_in, dlo, dhi = spans.s_in[pair], dz_lo[pair], dz_hi[pair]
    with np.errstate(divide="ignore", invalid="ignore"):
        s_top = np.where((k < 0) & (dhi < 0), dhi / k, -np.inf)
        s_bot = np.where((k > 0) & (dlo > 0), dlo / k, -np.inf)
    s_e = np.maximum(s_in, np.maximum(s_top, s_bot))
    cos_e = np.cos(elevations[beam])
    t = s_e / cos_e
    cos_inc = np.where(s_e > s_in, np.abs(np.sin(elevations[beam])), spans.cos_h[pair] * cos_e)
    return spans.obj[pair], beam * n_az + spans.col[pair], t, cos_inc


def nearest_per_ray(t: FloatArray, ray: IntArray, n_rays: int) -> tuple[FloatArray, IntArray]:
    """Per ray the smallest t over its candidates (inf when none) and the candidate index giving it (-1)."""
    best_t = np.full(n_rays, np.inf)
    np.minimum.at(best_t, ray, t)
    best = np.full(n_rays, -1, np.int64)
    win = np.flatnonzero(t <= best_t[ray])
    best[ray[win]] = win
    return best_t, best


class Lidar:
    """The lidar model: ``cast`` one sweep from a pose against a scene and dynamic boxes."""

    def __init__(self, config: LidarConfig | None = None) -> None:
        self.config = config or LidarConfig()
        cfg = self.config
        self.realism = Realism(cfg.beams, cfg.seed, cfg.texture_seed) if cfg.realism == "calibrated" else None

    @cached_property
    def dirs_sensor(self) -> FloatArray:
        """(beams * n_azimuth, 3) unit ray directions in the sensor frame, ray = beam * n_azimuth + column."""
        e = self.config.elevations_rad[:, None]
        a = self.config.azimuths_rad[None, :]
        d = np.stack(np.broadcast_arrays(np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)), axis=-1)
        return d.reshape(-1, 3)

    @cached_property
    def rings(self) -> IntArray:
        """(rays,) beam index of each ray."""
        return np.repeat(np.arange(self.config.beams, dtype=np.int64), self.config.n_azimuth)

    # long: the vectorised ray cast keeps its intermediate arrays in one scope to bound memory per sweep
    def cast(self, scene: Scene, static: Obstacles, map_T_sensor: SE3, rng: np.random.Generator, stamp_ns: int,
             dynamic_boxes: FloatArray | None = None) -> LidarResult:
        """Simulate one sweep (all rays at ``stamp_ns``; motion within the sweep is neglected)."""
        cfg = self.config
        o = map_T_sensor.translation
        d_s, rot = self.dirs_sensor, map_T_sensor.rotation
        # elementwise rotation: a BLAS matmul here spawns threads that stall on a busy machine
        dirs = d_s[:, :1] * rot[:, 0] + d_s[:, 1:2] * rot[:, 1] + d_s[:, 2:3] * rot[:, 2]
        n = int(dirs.shape[0])
        kind = np.full(n, -1, np.int64)
        t_best = np.full(n, np.inf)
        cos_inc = np.ones(n)
        mat = np.zeros(n, np.int64)
        # ground: plane through the ground under the sensor, refined on the height raster
        z0 = float(ground_height(scene, o[None, :2])[0][0])
        if self.realism is not None:
            g = self.realism.ground(scene, o, dirs, z0, cfg.max_range_m)
            down, tg, flat, inside, sink = g.down, g.t, g.flat, g.inside, g.cos_inc
        else:
            dz = dirs[:, 2]
            down = np.flatnonzero(dz < -1e-4)
            sink = -dz[down]
            dx, dy = dirs[down, 0], dirs[down, 1]
            hgt, wid = scene.material.shape
            zflat = scene.ground_z_m.ravel()
            ox, oy = (o[0] - scene.origin_m[0]) / scene.resolution_m, (o[1] - scene.origin_m[1]) / scene.resolution_m
            tg = (o[2] - z0) / sink
            for it in range(4):
                tg = np.minimum(tg, cfg.max_range_m * 2)
                cols = np.floor(ox + tg * (dx / scene.resolution_m)).astype(np.int64)
                rows = np.floor(oy + tg * (dy / scene.resolution_m)).astype(np.int64)
                inside = (rows >= 0) & (rows < hgt) & (cols >= 0) & (cols < wid)
                flat = np.where(inside, rows * wid + cols, 0)
                if it == 3:
                    break
                h = np.where(inside, zflat[flat], z0)
                tg = np.maximum((o[2] - h) / sink, 0.0)
        gmat = np.where(inside, scene.material.ravel()[flat], 0).astype(np.int64)
        ok = (gmat != Material.NONE) & (tg > cfg.min_range_m)
        t_best[down[ok]] = tg[ok]
        kind[down[ok]] = _GROUND
        mat[down[ok]] = gmat[ok]
        cos_inc[down] = sink
        paint = np.zeros(n)
        paint[down[ok]] = scene.paint.ravel()[flat[ok]] / 255.0
        # boxes: static ones near the sensor plus the dynamic agents; then cylinders
        boxes = static.boxes[static.near_boxes(o[:2], cfg.max_range_m)]
        n_static = boxes.shape[0]
        if dynamic_boxes is not None and len(dynamic_boxes):
            boxes = np.concatenate([boxes, np.asarray(dynamic_boxes, dtype=np.float64).reshape(-1, 8)])
        if self.realism is not None:
            boxes = self.realism.lift_vehicles(boxes)
        elev = cfg.elevations_rad
        box_of_ray = np.full(n, -1, np.int64)
        if boxes.shape[0]:
            spans = box_spans(o, boxes, cfg.n_azimuth)
            obj, ray, tb, cb = beam_hits(spans, boxes[:, 5], boxes[:, 6], float(o[2]), elev, cfg.n_azimuth)
            tmin, win = nearest_per_ray(tb, ray, n)
            closer = tmin < t_best
            t_best[closer] = tmin[closer]
            kind[closer] = _BOX
            cos_inc[closer] = cb[win[closer]]
            mat[closer] = boxes[obj[win[closer]], 7].astype(np.int64)
            box_of_ray[closer] = obj[win[closer]]
        cyl = static.cylinders[static.near_cylinders(o[:2], cfg.max_range_m)]
        if cyl.shape[0]:
            base = ground_height(scene, cyl[:, :2], z0)[0]
            spans = cylinder_spans(o, cyl, cfg.n_azimuth)
            obj, ray, tc, cc = beam_hits(spans, base, cyl[:, 3], float(o[2]), elev, cfg.n_azimuth)
            tmin, win = nearest_per_ray(tc, ray, n)
            closer = tmin < t_best
            t_best[closer] = tmin[closer]
            kind[closer] = _CYL
            cos_inc[closer] = cc[win[closer]]
            mat[closer] = cyl[obj[win[closer]], 4].astype(np.int64)
            box_of_ray[closer] = -1
        # returns: range limit, weak-signal loss, random dropout, range noise
        refl = _REFL_TABLE[mat]
        ground_hit = kind == _GROUND
        if self.realism is None:
            refl = np.where(ground_hit, refl + (PAINT_REFLECTIVITY - refl) * paint, refl)
        else:
            gi = np.flatnonzero(ground_hit)
            refl[gi] = self.realism.ground_reflectivity(o[:2] + dirs[gi, :2] * t_best[gi, None], refl[gi], paint[gi])
        cos_inc = np.clip(cos_inc, 0.0, 1.0)
        with np.errstate(invalid="ignore"):
            snr = refl * (0.2 + 0.8 * cos_inc) / np.maximum(t_best / 50.0, 0.05) ** 2
        cand = np.flatnonzero((kind >= 0) & (t_best <= cfg.max_range_m))
        if self.realism is None:
            p_keep = (1.0 - cfg.dropout) / (1.0 + (cfg.weak_signal / np.maximum(snr[cand], 1e-12)) ** 3)
            idx = cand[rng.random(cand.size) < p_keep]
            rng_m = t_best[idx] + rng.normal(0.0, cfg.range_noise_m, size=(idx.size,))
            gain = rng.normal(1.0, 0.05, size=(idx.size,))
            # intensity: reflectivity, incidence (Lambert-like with a floor) and a mild range falloff
            inten = refl[idx] * (0.3 + 0.7 * cos_inc[idx]) * np.exp(-t_best[idx] / 250.0) * gain
            inten32 = np.clip(inten * cfg.intensity_scale, 0.0, cfg.intensity_scale).astype(np.float32)
        else:
            idx, rng_m = self.realism.returns(rng, cand, t_best, snr, cfg.weak_signal)
            inten32 = self.realism.intensity(rng, refl[idx], cos_inc[idx], t_best[idx], self.rings[idx],
                                             cfg.intensity_scale)
        pts_sensor = self.dirs_sensor[idx] * rng_m[:, None]
        m_dyn = 0 if dynamic_boxes is None else len(dynamic_boxes)
        hits = np.zeros(m_dyn, np.int64)
        if m_dyn:
            dyn = box_of_ray[idx] - n_static
            hits = np.bincount(dyn[dyn >= 0], minlength=m_dyn).astype(np.int64)
        pts_map = o + dirs[idx] * rng_m[:, None]
        sweep = LidarSweep(stamp_ns=int(stamp_ns), frame_id="lidar", points_sensor=pts_sensor.astype(np.float32),
                           intensity=inten32, ring=self.rings[idx].copy(), intensity_scale=cfg.intensity_scale)
        return LidarResult(sweep, hits, pts_map, mat[idx])
