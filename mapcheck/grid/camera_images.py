"""Camera images -> ground layers: projection onto the lidar's ground, a classical marking detector, semantics.

Per camera a bird's-eye-view raster (``ImageParams.cell_m``, in front of the camera out to ``max_range_m``)
gets remap tables once (``CameraTables``): each cell's pixel on the flat ground z = 0 of base_link and the
pixel's first-order shift per metre of ground height. Per image the cells' ground height comes from the
sweep's lidar ground (``SweepGround``, re-projected exactly where it is more than ``exact_dz_m`` off the plane),
cells behind a lidar obstacle (seen from the camera) are dropped, and one ``cv2.remap`` warps the image into
the raster. Markings: a white top-hat (image - opening with a square of about 0.65 m, larger where a pixel's
footprint along the ray is longer), relative to the opened background, mapped linearly from ``contrast_lo`` ..
``contrast_hi`` to a paint likelihood 0..1. Semantics from colour: green or brown -> grass, grey brighter than
``road_brightness`` x the near ground's 25th percentile -> sidewalk, else road. Both become ``GroundLayer``s
of twice the cell size in the map frame, with a confidence per cell that falls with range and with the angle
off the optical axis; the accumulator averages them by that weight (grid/camera.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from mapcheck.geo import SE3
from mapcheck.grid.camera_ground import SweepGround
from mapcheck.logs.images import CameraImage
from mapcheck.logs.types import GroundLayer
from mapcheck.typing import BoolArray, Float32Array, FloatArray, Int32Array


@dataclass(frozen=True)
class ImageParams:
    """Constants of the camera path (metres unless named otherwise)."""

    cell_m: float = 0.13  # detector raster; layers come out at 2 x cell_m
    min_range_m: float = 3.0
    max_range_m: float = 30.0
    max_side_m: float = 26.0
    tophat_m: tuple[float, float, float] = (0.65, 0.9, 1.3)  # kernel sides, by footprint band
    band_footprint_m: tuple[float, float] = (0.35, 1.0)  # footprint along the ray at the band limits
    contrast_lo: float = 0.2
    contrast_hi: float = 0.9
    weight_range_m: float = 20.0  # confidence 1 / (1 + (r / weight_range_m)^2) x cos^2(off-axis angle)
    min_weight: float = 0.05
    occlusion_margin_m: float = 0.3
    n_azimuth: int = 720
    exact_dz_m: float = 0.4
    road_brightness: float = 1.45


@dataclass(frozen=True)
class CameraTables:
    """One camera's raster geometry and flat-ground remap tables (all (ny, nx) arrays, base_link metres)."""

    base_T_grid: SE3  # cell (r, c) centre at (c + 0.5, r + 0.5) * cell_m in this frame
    xb: Float32Array
    yb: Float32Array
    u0: Float32Array
    v0: Float32Array
    du_dz: Float32Array
    dv_dz: Float32Array
    in_image: BoolArray
    range_m: Float32Array  # from the camera's foot point
    az_bin: Int32Array  # azimuth bin seen from the camera
    weight: Float32Array
    band: Int32Array
    cam_xy: FloatArray


_CACHE: dict[tuple[object, ...], CameraTables] = {}


def _key(img: CameraImage, p: ImageParams) -> tuple[object, ...]:
    m, t = img.model, img.base_T_camera
    return (img.camera, m.width, m.height, m.k.tobytes(), m.d, m.distortion, t.rotation.tobytes(),
            t.translation.tobytes(), p)


def camera_tables(img: CameraImage, p: ImageParams) -> CameraTables:
    """The tables of an image's camera (cached per calibration and extrinsic)."""
    key = _key(img, p)
    found = _CACHE.get(key)
    if found is None:
        if len(_CACHE) >= 32:
            _CACHE.clear()
        found = _CACHE[key] = _build_tables(img, p)
    return found


def _project(img: CameraImage, xb: FloatArray, yb: FloatArray, zb: FloatArray) -> tuple[FloatArray, FloatArray,
                                                                                          FloatArray]:
    """(u, v, z_optical) of base_link points."""
    t = img.base_T_camera
    r, c = t.rotation, t.translation
    dx, dy, dz = xb.ravel() - c[0], yb.ravel() - c[1], zb.ravel() - c[2]
    # R^T (p - t), written out: a BLAS matmul of (N, 3) by (3, 3) stalls on a busy machine
    p_opt = np.stack([r[0, k] * dx + r[1, k] * dy + r[2, k] * dz for k in range(3)], axis=1)
    u, v, _ = img.model.project(p_opt)
    return u.reshape(xb.shape), v.reshape(xb.shape), p_opt[:, 2].reshape(xb.shape)


def _build_tables(img: CameraImage, p: ImageParams) -> CameraTables:
    t = img.base_T_camera
    axis = t.rotation[:, 2]
    yaw = math.atan2(float(axis[1]), float(axis[0]))
    cam_xy = t.translation[:2].copy()
    half = min(0.5 * img.model.hfov_rad + math.radians(5.0), math.radians(80.0))
    side = min(p.max_side_m, p.max_range_m * math.tan(half))
    nx = 2 * int(math.ceil(p.max_range_m / p.cell_m / 2))
    ny = 2 * int(math.ceil(2 * side / p.cell_m / 2))
    c, s = math.cos(yaw), math.sin(yaw)
    corner = cam_xy + np.array([s * side, -c * side])  # (x' = 0, y' = -side) in base_link
    base_T_grid = SE3(np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]), np.array([corner[0], corner[1], 0.0]))
    xg, yg = np.meshgrid((np.arange(nx) + 0.5) * p.cell_m, (np.arange(ny) + 0.5) * p.cell_m)
    xb = corner[0] + c * xg - s * yg
    yb = corner[1] + s * xg + c * yg
    u0, v0, z_opt = _project(img, xb, yb, np.zeros_like(xb))
    u1, v1, _ = _project(img, xb, yb, np.full_like(xb, 0.1))
    rng_m = np.hypot(xb - cam_xy[0], yb - cam_xy[1])
    dist = np.sqrt(rng_m**2 + float(t.translation[2]) ** 2)
    cos_axis = np.clip(z_opt / np.maximum(dist, 1e-6), 0.0, 1.0)
    weight = cos_axis**2 / (1.0 + (rng_m / p.weight_range_m) ** 2)
    in_image = (u0 > -0.5) & (u0 < img.model.width - 0.5) & (v0 > -0.5) & (v0 < img.model.height - 0.5)
    in_image &= (z_opt > 0.1) & (rng_m >= p.min_range_m) & (rng_m <= p.max_range_m) & (weight >= p.min_weight)
    az = np.arctan2(yb - cam_xy[1], xb - cam_xy[0])
    az_bin = ((az + math.pi) * (p.n_azimuth / (2 * math.pi))).astype(np.int32) % p.n_azimuth
    footprint = rng_m**2 / (float(img.model.k[1, 1]) * max(float(t.translation[2]), 0.3))
    band = np.digitize(footprint, np.array(p.band_footprint_m)).astype(np.int32)
    f32 = np.float32
    return CameraTables(base_T_grid, xb.astype(f32), yb.astype(f32), u0.astype(f32), v0.astype(f32),
                        ((u1 - u0) / 0.1).astype(f32), ((v1 - v0) / 0.1).astype(f32), in_image, rng_m.astype(f32),
                        az_bin, weight.astype(f32), band, cam_xy)


def _ground_dz(img: CameraImage, tab: CameraTables, ground: SweepGround) -> Float32Array:
    """Ground height above the image's base_link plane at each cell, from the sweep's ground."""
    sweep_T_img = ground.map_T_base.inverse().compose(img.map_T_base)
    r, t = sweep_T_img.rotation.astype(np.float32), sweep_T_img.translation.astype(np.float32)
    xs = r[0, 0] * tab.xb + r[0, 1] * tab.yb + t[0]
    ys = r[1, 0] * tab.xb + r[1, 1] * tab.yb + t[1]
    zs = r[2, 0] * tab.xb + r[2, 1] * tab.yb + t[2]
    return np.asarray(ground.height_at(xs, ys) - zs, dtype=np.float32)


def _unoccluded(img: CameraImage, tab: CameraTables, ground: SweepGround, p: ImageParams) -> BoolArray:
    """Cells nearer to the camera than the first lidar obstacle in their direction (less a margin)."""
    obst = ground.obstacles_xy
    if len(obst) == 0:
        return np.ones(tab.range_m.shape, bool)
    img_T_sweep = img.map_T_base.inverse().compose(ground.map_T_base)
    r, t = img_T_sweep.rotation, img_T_sweep.translation
    ox = r[0, 0] * obst[:, 0] + r[0, 1] * obst[:, 1] + t[0] - tab.cam_xy[0]
    oy = r[1, 0] * obst[:, 0] + r[1, 1] * obst[:, 1] + t[1] - tab.cam_xy[1]
    b = ((np.arctan2(oy, ox) + math.pi) * (p.n_azimuth / (2 * math.pi))).astype(np.int64) % p.n_azimuth
    near = np.full(p.n_azimuth, np.inf, np.float32)
    np.minimum.at(near, b, np.hypot(ox, oy).astype(np.float32))
    near = np.minimum(near, np.minimum(np.roll(near, 1), np.roll(near, -1)))  # bins between two lidar columns
    return np.asarray(tab.range_m < near[tab.az_bin] - np.float32(p.occlusion_margin_m))


def marking_likelihood(gray: Float32Array, valid: BoolArray, band: Int32Array, p: ImageParams) -> Float32Array:
    """Paint likelihood 0..1 per cell: white top-hat over the opened background, by footprint band."""
    g = np.where(valid, gray, np.float32(255.0)).astype(np.float32)  # unseen cells never look darker
    out = np.zeros(g.shape, np.float32)
    for b, side_m in enumerate(p.tophat_m):
        sel = valid & (band == b)
        if not sel.any():
            continue
        n = max(3, 2 * int(round(side_m / p.cell_m / 2)) + 1)
        opened = cv2.morphologyEx(g, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_RECT, (n, n)))
        contrast = (g - opened) / np.maximum(opened, np.float32(10.0))
        lik = np.clip((contrast - p.contrast_lo) / (p.contrast_hi - p.contrast_lo), 0.0, 1.0)
        out[sel] = lik[sel]
    return out


def vegetation(bev: np.ndarray) -> BoolArray:
    """Cells whose smoothed colour is green (grass) or brown (soil): no paint there."""
    col = cv2.blur(bev.astype(np.float32), (5, 5))
    b, g, r = col[..., 0], col[..., 1], col[..., 2]
    total = b + g + r + np.float32(1.0)
    gn, rn, bn = g / total, r / total, b / total
    return np.asarray(((gn > 0.37) & (gn > rn + 0.03)) | ((rn > 0.37) & (bn < 0.30)))


def semantic_classes(green: BoolArray, gray: Float32Array, valid: BoolArray, near: BoolArray,
                     marking: Float32Array, p: ImageParams) -> Float32Array:
    """Class ids (1 road, 2 sidewalk, 3 grass; NaN unseen) from the smoothed colour of each cell."""
    bright = cv2.blur(gray, (5, 5))
    ref_cells = bright[valid & near]
    if ref_cells.size < 50:
        ref_cells = bright[valid]
    ref = float(np.percentile(ref_cells, 25)) if ref_cells.size else 1.0
    cls = np.where(green, 3.0, np.where(bright > p.road_brightness * ref, 2.0, 1.0)).astype(np.float32)
    cls[marking > 0.3] = 1.0
    cls[~valid] = np.nan
    return cls


def image_layers(img: CameraImage, ground: SweepGround | None, p: ImageParams | None = None,
                 semantics: bool = True) -> list[GroundLayer]:
    """The markings (and, for colour images, semantics) layers of one image, in the map frame."""
    p = p or ImageParams()
    tab = camera_tables(img, p)
    u, v, valid = tab.u0, tab.v0, tab.in_image
    if ground is not None:
        dz = _ground_dz(img, tab, ground)
        u, v = tab.u0 + tab.du_dz * dz, tab.v0 + tab.dv_dz * dz
        far_off = np.flatnonzero((np.abs(dz) > p.exact_dz_m) & valid)
        if len(far_off):  # off the plane by more than the first-order step is good for: projected exactly
            ue, ve, _ = _project(img, tab.xb.ravel()[far_off].astype(np.float64),
                                 tab.yb.ravel()[far_off].astype(np.float64), dz.ravel()[far_off].astype(np.float64))
            u.ravel()[far_off], v.ravel()[far_off] = ue, ve
        inside = (u > -0.5) & (u < img.model.width - 0.5) & (v > -0.5) & (v < img.model.height - 0.5)
        valid = valid & inside & _unoccluded(img, tab, ground, p)
    if not valid.any():
        return []
    bev = cv2.remap(img.image, u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    colour = bev.ndim == 3
    gray = np.asarray(cv2.cvtColor(bev, cv2.COLOR_BGR2GRAY) if colour else bev, dtype=np.float32)
    marking = marking_likelihood(gray, valid, tab.band, p)
    green = vegetation(bev) if colour else np.zeros(valid.shape, bool)
    marking[green] = 0.0
    res = 2 * p.cell_m
    map_T_grid = img.map_T_base.compose(tab.base_T_grid)
    seen = valid.astype(np.float32)
    den = _half(seen)
    ok = den >= 0.5
    weight = np.where(ok, _half(tab.weight * seen) / np.maximum(den, 1e-6), 0.0).astype(np.float32)
    values = np.where(ok, _half_max(marking * seen), np.nan).astype(np.float32)  # a thin line stays whole
    layers = [GroundLayer(img.stamp_ns, "map", "markings", res, map_T_grid, values, weight)]
    if semantics and colour:
        cls = semantic_classes(green, gray, valid, tab.range_m < 15.0, marking, p)[::2, ::2]
        cls = np.where(ok, cls, np.nan).astype(np.float32)
        layers.append(GroundLayer(img.stamp_ns, "map", "semantics", res, map_T_grid, cls, weight))
    return layers


def _half_max(a: Float32Array) -> Float32Array:
    """Maximum over 2 x 2 cells."""
    h, w = a.shape[0] // 2 * 2, a.shape[1] // 2 * 2
    return np.maximum(np.maximum(a[0:h:2, 0:w:2], a[1:h:2, 0:w:2]), np.maximum(a[0:h:2, 1:w:2], a[1:h:2, 1:w:2]))


def _half(a: Float32Array) -> Float32Array:
    """Mean over 2 x 2 cells."""
    h, w = a.shape
    return np.asarray(cv2.resize(a.astype(np.float32), (w // 2, h // 2), interpolation=cv2.INTER_AREA),
                      dtype=np.float32)
