"""The calibrated lidar model (``LidarConfig.realism = "calibrated"``): what real sensors do that the ideal does not.

Calibrated to real sweeps of two stacked VLP-32C at a city intersection (docs/simulator.md, "Lidar realism"):
weak paint contrast that varies with wear and from drive to drive, bright returns off the paint (manholes, patches,
tar seams, debris), textured asphalt, per-laser gains and offsets, integer intensities that rise again far out,
intensity noise between adjacent firings, dropout in clusters along the azimuth (a 2-state Markov chain), range
noise growing with range with heavy tails (a Gaussian mixture), rough ground, kerb faces that return points, and
vehicles with a ground clearance. The ground textures belong to the place (one periodic tile from
``texture_seed``, the same for every drive); per-laser calibration and the drive's paint contrast come from the
sensor's ``seed``; per-firing noise from the sweep's generator. Vectorised numpy; this module knows no LidarConfig.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from mapcheck.sim.scene import Material, Scene
from mapcheck.typing import BoolArray, Float32Array, FloatArray, IntArray

REALISM_MODES: tuple[str, ...] = ("ideal", "calibrated")

# Velodyne VLP-32C vertical angles (user manual, laser ids sorted ascending): dense around -1..+1 deg
VLP32C_DEG: tuple[float, ...] = (
    -25.0, -15.639, -11.31, -8.843, -7.254, -6.148, -5.333, -4.667, -4.0, -3.667, -3.333, -3.0, -2.667, -2.333,
    -2.0, -1.667, -1.333, -1.0, -0.667, -0.333, 0.0, 0.333, 0.667, 1.0, 1.333, 1.667, 2.333, 3.333, 4.667, 7.0,
    10.333, 15.0,
)
# HDL-64E style: a lower block of 32 lasers -24.9..-8.83 deg (~0.52 deg apart), an upper one -8.33..+2 (1/3 deg)
HDL64_DEG: tuple[float, ...] = tuple(
    round(float(v), 3) for v in np.concatenate([np.linspace(-24.9, -8.83, 32), np.linspace(-8.33, 2.0, 32)])
)
# Pandar128 style: 0.125 deg apart over -6..+1.875 deg, 0.25 deg to -10.25, 0.5 deg to -25, ~0.8 deg up to +15
PANDAR128_DEG: tuple[float, ...] = tuple(
    round(float(v), 3)
    for v in np.concatenate([np.linspace(-25.0, -10.5, 30), np.linspace(-10.25, -6.25, 17),
                             np.linspace(-6.0, 1.875, 64), np.linspace(2.25, 15.0, 17)])
)

_TILE = 1024  # texture tile cells per side (periodic)
_TILE_RES_M = 0.25  # -> the textures repeat every 256 m


@dataclass(frozen=True)
class RealismParams:
    """The calibrated model's constants (each figure it is calibrated to is in docs/simulator.md)."""

    height_std_m: float = 0.02  # rough ground: low-frequency height texture
    height_corr_m: float = 4.0
    texture_log_std: float = 0.3  # asphalt reflectivity texture (log), correlated over ~0.6 and ~4 m
    wear_mean: float = 0.65  # share of a marking's paint that still reflects, varying along it over ~1.5 m
    contrast: tuple[float, float] = (0.4, 1.3)  # per-drive paint contrast: excess at full visibility and wear 1
    no_contrast_share: float = 0.12  # drives whose paint shows (almost) no contrast
    laser_gain_log_std: float = 0.1  # per-laser intensity gain (log) and offset (intensity units)
    laser_offset_std: float = 1.0
    firing_noise: float = 0.13  # relative intensity noise per firing
    far_rise: float = 0.4  # intensity x (1 + far_rise * clip((r - 20 m) / 30 m, 0, 1))
    drop_good: float = 0.008  # dropout per firing in the good / bad state of the azimuth chain
    drop_bad: float = 0.85
    bad_share: float = 0.07  # stationary share of firings in the bad state
    bad_run: float = 4.0  # mean bad-state run (azimuth columns)
    range_noise_m: tuple[float, float] = (0.003, 0.00036)  # robust std = a + b * range
    range_tail: tuple[float, float] = (0.1, 3.5)  # heavy tails: this share of returns has this times the std
    vehicle_clearance_m: float = 0.18  # vehicle boxes start this far above the ground
    kerb_cos: float = 0.6  # incidence on a kerb face (its orientation is unknown to the raster)


@dataclass(frozen=True)
class GroundTextures:
    """Periodic tiles (``_TILE`` cells of ``_TILE_RES_M``) fixed to the map frame."""

    height_m: Float32Array  # rough ground
    gain: Float32Array  # bare-ground reflectivity factor: texture x bright spots
    wear: Float32Array  # paint that still reflects, 0..1

    def cells(self, x: FloatArray, y: FloatArray) -> IntArray:
        """Flat tile index under map points (nearest cell)."""
        c = np.floor(x * (1.0 / _TILE_RES_M)).astype(np.int64) & (_TILE - 1)
        r = np.floor(y * (1.0 / _TILE_RES_M)).astype(np.int64) & (_TILE - 1)
        return r * _TILE + c

    def height(self, x: FloatArray, y: FloatArray) -> FloatArray:
        """Bilinear rough-ground height at map points."""
        u, v = x * (1.0 / _TILE_RES_M), y * (1.0 / _TILE_RES_M)
        fu, fv = np.floor(u), np.floor(v)
        au, av = u - fu, v - fv
        c0, r0 = fu.astype(np.int64) & (_TILE - 1), fv.astype(np.int64) & (_TILE - 1)
        c1, r1 = (c0 + 1) & (_TILE - 1), (r0 + 1) * _TILE & (_TILE * _TILE - 1)
        r0 = r0 * _TILE
        h = self.height_m.ravel()
        top = h[r0 + c0] + (h[r0 + c1] - h[r0 + c0]) * au
        bot = h[r1 + c0] + (h[r1 + c1] - h[r1 + c0]) * au
        return np.asarray(top + (bot - top) * av, dtype=np.float64)


def _field(rng: np.random.Generator, corr_m: float) -> FloatArray:
    """A periodic Gaussian random field of unit std on the tile, correlated over ``corr_m`` (Gaussian kernel).

    Made on a coarser grid (1 m, or 0.5 m below 1.2 m correlation: the spectrum is negligible beyond its Nyquist
    frequency) and upsampled cubically with wrapped borders, which keeps it periodic and costs little.
    """
    import cv2

    res = 1.0 if corr_m >= 1.2 else 0.5
    n = int(round(_TILE * _TILE_RES_M / res))
    f = np.fft.rfft2(rng.standard_normal((n, n)))
    a = -2.0 * (math.pi * corr_m) ** 2
    f *= np.exp(a * np.fft.fftfreq(n, d=res) ** 2)[:, None]
    f *= np.exp(a * np.fft.rfftfreq(n, d=res) ** 2)[None, :]
    coarse = np.pad(np.fft.irfft2(f, s=(n, n)).astype(np.float32), 2, mode="wrap")
    k = int(round(res / _TILE_RES_M))
    g = cv2.resize(coarse, (coarse.shape[1] * k, coarse.shape[0] * k), interpolation=cv2.INTER_CUBIC)[2 * k:-2 * k,
                                                                                                       2 * k:-2 * k]
    return np.asarray(g / max(float(g.std()), 1e-12), dtype=np.float64)


def _bright_spots(rng: np.random.Generator) -> Float32Array:
    """Reflectivity factor of manholes, patches, tar seams and reflective debris (1 elsewhere)."""
    import cv2  # only where the textures are made: importing the lidar needs no OpenCV

    img = np.ones((_TILE, _TILE), np.float32)
    area = (_TILE * _TILE_RES_M) ** 2
    px = 1.0 / _TILE_RES_M

    def centres(per_1000m2: float) -> FloatArray:
        return rng.uniform(0, _TILE, size=(rng.poisson(per_1000m2 * area / 1000.0), 2))

    for x, y in centres(1.5):  # repaired patches: larger, mildly brighter
        w, h = rng.uniform(1.0, 4.0, 2) * px
        cv2.rectangle(img, (int(x), int(y)), (int(x + w), int(y + h)), float(rng.uniform(1.3, 2.2)), -1)
    for x, y in centres(0.7):  # tar seams: thin straight lines
        a, length = rng.uniform(0, math.pi), rng.uniform(3.0, 15.0) * px
        end = (int(x + length * math.cos(a)), int(y + length * math.sin(a)))
        cv2.line(img, (int(x), int(y)), end, float(rng.uniform(3.0, 6.0)), 1)
    for x, y in centres(1.0):  # manhole and gully covers
        cv2.circle(img, (int(x), int(y)), int(round(rng.uniform(0.25, 0.4) * px)), float(rng.uniform(4.0, 8.0)), -1)
    for x, y in centres(2.0):  # reflective debris: one cell
        img[int(y), int(x)] = float(rng.uniform(4.0, 12.0))
    return img


def ground_textures(texture_seed: int, params: RealismParams | None = None) -> GroundTextures:
    """The textures of the place, the same for every drive with the same ``texture_seed`` (cached)."""
    return _textures(texture_seed, params or RealismParams())


@lru_cache(maxsize=4)
def _textures(texture_seed: int, params: RealismParams) -> GroundTextures:
    rng = np.random.default_rng(np.random.SeedSequence([texture_seed, 0x7E57]))
    height = params.height_std_m * _field(rng, params.height_corr_m)
    tex = 0.5 * _field(rng, 4.0) + 0.866 * _field(rng, 0.6)
    gain = np.exp(params.texture_log_std * tex) * _bright_spots(rng)
    wear = np.clip(params.wear_mean + 0.3 * _field(rng, 1.5), 0.0, 1.0)
    return GroundTextures(height.astype(np.float32), gain.astype(np.float32), wear.astype(np.float32))


def markov_dropout(rng: np.random.Generator, n: int, params: RealismParams) -> BoolArray:
    """(n,) lost firings: a 2-state (good / bad) chain along consecutive rays, run lengths geometric."""
    bad_run = params.bad_run
    good_run = bad_run * (1.0 - params.bad_share) / params.bad_share
    m = int(n / (good_run + bad_run) * 1.5) + 8
    runs = np.empty(2 * m, np.int64)
    runs[0::2] = rng.geometric(1.0 / good_run, m)
    runs[1::2] = rng.geometric(1.0 / bad_run, m)
    start = int(rng.integers(0, int(good_run + bad_run)))
    while int(runs.sum()) < n + start:  # practically never: 1.5x the expected number of runs
        runs = np.concatenate([runs, runs])
    bad = np.repeat(np.arange(runs.size) % 2 == 1, runs)[start:start + n]
    p = np.where(bad, np.float32(params.drop_bad), np.float32(params.drop_good))
    return np.asarray(rng.random(n, dtype=np.float32) < p, dtype=np.bool_)


class _RasterRays:
    """Height-raster lookups along rays ``o + t * (dx, dy)`` (optionally of a subset ``sel`` of them)."""

    def __init__(self, scene: Scene, o: FloatArray, dx: FloatArray, dy: FloatArray, z0: float) -> None:
        inv = 1.0 / scene.resolution_m
        self.ox, self.oy = (o[0] - scene.origin_m[0]) * inv, (o[1] - scene.origin_m[1]) * inv
        self.dxr, self.dyr = dx * inv, dy * inv
        self.hgt, self.wid = scene.material.shape
        self.zflat = scene.ground_z_m.ravel()
        self.z0 = z0

    def lookup(self, t: FloatArray, sel: IntArray | None = None) -> tuple[FloatArray, IntArray, BoolArray]:
        dxr, dyr = (self.dxr, self.dyr) if sel is None else (self.dxr[sel], self.dyr[sel])
        cols = np.floor(self.ox + t * dxr).astype(np.int64)
        rows = np.floor(self.oy + t * dyr).astype(np.int64)
        inside = (rows >= 0) & (rows < self.hgt) & (cols >= 0) & (cols < self.wid)
        flat = np.where(inside, rows * self.wid + cols, 0)
        return np.where(inside, self.zflat[flat], self.z0), flat, inside

    def z(self, t: FloatArray, sel: IntArray | None = None) -> FloatArray:
        return self.lookup(t, sel)[0]


@dataclass(frozen=True)
class GroundHits:
    """Where downward rays meet the ground: ``down`` ray indices, range ``t``, raster cell, incidence."""

    down: IntArray
    t: FloatArray
    flat: IntArray  # flat raster index (0 where outside)
    inside: BoolArray
    cos_inc: FloatArray


class Realism:
    """The calibrated model of one sensor: its lasers' calibration, the drive's paint contrast, the textures."""

    def __init__(self, beams: int, seed: int, texture_seed: int = 0, params: RealismParams | None = None) -> None:
        self.params = p = params or RealismParams()
        rng = np.random.default_rng(np.random.SeedSequence([seed, 0x11DA4]))
        self.laser_gain = np.exp(rng.normal(0.0, p.laser_gain_log_std, beams))
        self.laser_offset = rng.normal(0.0, p.laser_offset_std, beams)
        none = rng.random() < p.no_contrast_share
        self.paint_contrast = float(rng.uniform(0.0, 0.1) if none else rng.uniform(*p.contrast))
        self.textures = ground_textures(texture_seed, p)

    def ground(self, scene: Scene, o: FloatArray, dirs: FloatArray, z0: float, max_range_m: float) -> GroundHits:
        """Ground hits on the height raster plus rough ground; rays caught by a step (a kerb) hit its face.

        The fixed point of the ideal model, iterated only on the rays that still move; rays that oscillate between
        two heights hit the step between them (bisection); then one step on the smooth rough-ground texture.
        """
        down = np.flatnonzero(dirs[:, 2] < -1e-4)
        sink = -dirs[down, 2]
        dx, dy = dirs[down, 0], dirs[down, 1]
        grid = _RasterRays(scene, o, dx, dy, z0)
        t = np.minimum((o[2] - z0) / sink, max_range_m * 2)
        h = grid.z(t)
        prev, t = t, np.maximum((o[2] - h) / sink, 0.0)
        act = np.flatnonzero(np.abs(t - prev) * sink > 1e-4)
        for _ in range(3):
            if not act.size:
                break
            ta = np.minimum(t[act], max_range_m * 2)
            ha = grid.z(ta, act)
            tn = np.maximum((o[2] - ha) / sink[act], 0.0)
            prev[act], h[act], t[act] = ta, ha, tn
            act = act[np.abs(tn - ta) * sink[act] > 1e-4]
        stuck = act[np.abs(t[act] - prev[act]) * sink[act] > 0.01]  # oscillating between two heights: a step
        face = np.zeros(down.size, np.bool_)
        if stuck.size:
            lo, hi = np.minimum(prev[stuck], t[stuck]), np.maximum(prev[stuck], t[stuck])
            for _ in range(8):  # bisection: the ray is above the surface at lo, below it at hi
                mid = 0.5 * (lo + hi)
                above = o[2] - mid * sink[stuck] > grid.z(mid, stuck)
                lo, hi = np.where(above, mid, lo), np.where(above, hi, mid)
            t[stuck] = hi
            face[stuck] = hi > lo + 1e-6
        # rough ground: one fixed-point step on the smooth, low texture; not where it would cross a step
        t = np.minimum(t, max_range_m * 2)
        tex = self.textures.height(o[0] + t * dx, o[1] + t * dy)
        rough = np.where(face, t, np.maximum((o[2] - h - tex) / sink, 0.0))
        z, flat, inside = grid.lookup(rough)
        crossed = np.flatnonzero((np.abs(z - h) > 0.05) & ~face)
        if crossed.size:
            rough[crossed] = t[crossed]
            _, flat[crossed], inside[crossed] = grid.lookup(t[crossed], crossed)
        cos_inc = np.where(face, self.params.kerb_cos * np.sqrt(1.0 - sink**2), sink)
        return GroundHits(down, np.minimum(rough, max_range_m * 2), flat, inside, cos_inc)

    def lift_vehicles(self, boxes: FloatArray) -> FloatArray:
        """Boxes with vehicles (taller than 1 m) starting ``vehicle_clearance_m`` above their base."""
        veh = (boxes[:, 7] == float(Material.VEHICLE)) & (boxes[:, 6] - boxes[:, 5] > 1.0)
        if not veh.any():
            return boxes
        out = boxes.copy()
        out[veh, 5] += self.params.vehicle_clearance_m
        return out

    def ground_reflectivity(self, xy_m: FloatArray, refl: FloatArray, paint: FloatArray) -> FloatArray:
        """Bare-ground reflectivity x texture (bright spots included), x (1 + contrast x visibility x wear)."""
        cells = self.textures.cells(xy_m[:, 0], xy_m[:, 1])
        out = refl * self.textures.gain.ravel()[cells]
        painted = paint > 0
        if painted.any():
            wear = self.textures.wear.ravel()[cells[painted]]
            out[painted] *= 1.0 + self.paint_contrast * paint[painted] * wear
        return out

    def returns(self, rng: np.random.Generator, cand: IntArray, t: FloatArray, snr: FloatArray, weak_signal: float
                ) -> tuple[IntArray, FloatArray]:
        """Kept rays among candidates (Markov dropout, weak-signal loss) and their noisy ranges."""
        n = int(t.size)
        lost = markov_dropout(rng, n, self.params)
        p_keep = 1.0 / (1.0 + (weak_signal / np.maximum(snr[cand], 1e-12)) ** 3)
        keep = (rng.random(cand.size, dtype=np.float32) < p_keep) & ~lost[cand]
        idx = cand[keep]
        a, b = self.params.range_noise_m
        share, wide = self.params.range_tail
        sigma = (a + b * t[idx]) / _robust_std_of_mixture(share, wide)
        z = rng.standard_normal(idx.size, dtype=np.float32)
        z[rng.random(idx.size, dtype=np.float32) < share] *= wide
        return idx, t[idx] + z * sigma

    def intensity(self, rng: np.random.Generator, refl: FloatArray, cos_inc: FloatArray, t: FloatArray,
                  ring: IntArray, scale: float) -> Float32Array:
        """Integer intensities 0..scale: reflectivity, incidence, range (rising again far out), laser calibration."""
        p = self.params
        far = 1.0 + p.far_rise * np.clip((t - 20.0) / 30.0, 0.0, 1.0)
        noise = np.maximum(1.0 + p.firing_noise * rng.standard_normal(t.size, dtype=np.float32), 0.0)
        inten = refl * (0.3 + 0.7 * cos_inc) * np.exp(-t / 250.0) * far * noise
        inten = inten * self.laser_gain[ring] * scale + self.laser_offset[ring]
        return np.asarray(np.clip(np.rint(inten), 0.0, scale), dtype=np.float32)


@lru_cache(maxsize=8)
def _robust_std_of_mixture(share: float, wide: float) -> float:
    """1.4826 x median |x| of the range-noise mixture with unit core std (numerically, once)."""
    r = np.random.default_rng(0)
    x = r.standard_normal(400_001) * np.where(r.random(400_001) < share, wide, 1.0)
    return float(1.4826 * np.median(np.abs(x)))
