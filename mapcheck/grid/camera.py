"""Camera-derived ground layers (markings, semantics) resampled into the world accumulator.

A GroundLayer is a raster in ``frame_id`` (map, or the vehicle's base frame); each new layer is warped into
the accumulator cells it covers. Cells the layer saw (not NaN) update a running mean over at most ``MEAN_CAP``
observations (then an exponential average with weight 1 / MEAN_CAP), which averages out per-frame camera noise
and still follows a change. Markings average the paint likelihood 0..1 (bilinear, NaN-aware); semantics average
the one-hot indicators of road, sidewalk and grass (class ids by nearest neighbour; id 0 "unknown" is no
observation, id 4 "other" counts as none of the three).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from mapcheck.geo import SE2, SE3
from mapcheck.grid.accumulator import WorldLayers
from mapcheck.logs.types import GroundLayer
from mapcheck.typing import AnyArray, FloatArray

SEMANTIC_CHANNELS: tuple[tuple[str, int], ...] = (("sem_road", 1), ("sem_sidewalk", 2), ("sem_grass", 3))
CAMERA_LAYERS: dict[str, tuple[float, type[np.generic]]] = {
    "markings": (0.0, np.float32),
    "markings_n": (0.0, np.float32),
    **{name: (0.0, np.float32) for name, _ in SEMANTIC_CHANNELS},
    "semantics_n": (0.0, np.float32),
}
MEAN_CAP = 10.0

MAP_FRAME_IDS = frozenset({"map", "world", "odom", "earth", ""})


def layer_pose_in_map(layer: GroundLayer, map_T_base: SE3) -> SE2:
    """Planar map_T_grid of a layer given in the map frame or in the vehicle frame."""
    if layer.frame_id in MAP_FRAME_IDS:
        return layer.frame_T_grid.to_se2()
    return map_T_base.compose(layer.frame_T_grid).to_se2()


def _layer_pixel_T_map(layer: GroundLayer, map_T_grid: SE2) -> FloatArray:
    """3x3 affine: map x, y -> layer pixel (x = c, y = r, centres at integers), per GroundLayer's cell convention."""
    s = 1.0 / layer.resolution_m
    px_T_grid = np.array([[s, 0.0, -0.5], [0.0, s, -0.5], [0.0, 0.0, 1.0]])
    return np.asarray(px_T_grid @ map_T_grid.inverse().matrix, dtype=np.float64)


def integrate_ground_layer(world: WorldLayers, layer: GroundLayer, map_T_base: SE3) -> bool:
    """Warp one layer into the accumulator; True when it covered any accumulator cell."""
    values = np.asarray(layer.values, dtype=np.float32)
    if values.ndim != 2 or values.size == 0 or not math.isfinite(layer.resolution_m) or layer.resolution_m <= 0:
        return False
    map_T_grid = layer_pose_in_map(layer, map_T_base)
    finite = np.isfinite(values)
    rows_seen, cols_seen = np.flatnonzero(finite.any(axis=1)), np.flatnonzero(finite.any(axis=0))
    if rows_seen.shape[0] == 0:
        return False
    # Only the part the camera saw (a wedge): crop the raster to it and move its origin accordingly.
    r0, r1, c0, c1 = int(rows_seen[0]), int(rows_seen[-1]) + 1, int(cols_seen[0]), int(cols_seen[-1]) + 1
    values, finite = values[r0:r1, c0:c1], finite[r0:r1, c0:c1]
    map_T_grid = map_T_grid.compose(SE2(c0 * layer.resolution_m, r0 * layer.resolution_m, 0.0))
    acc_T_map = world.grid.pixel_T_map()
    lay_T_map = _layer_pixel_T_map(layer, map_T_grid)
    # Bounding box of the layer in accumulator pixels.
    h, w = values.shape
    corners_grid = np.array([[0, 0], [w, 0], [0, h], [w, h]], dtype=np.float64) * layer.resolution_m
    corners_map = map_T_grid.apply(corners_grid)
    uv = corners_map @ acc_T_map[:2, :2].T + acc_T_map[:2, 2]
    size = world.grid.size
    u0, v0 = max(0, int(math.floor(uv[:, 0].min()))), max(0, int(math.floor(uv[:, 1].min())))
    u1, v1 = min(size, int(math.ceil(uv[:, 0].max())) + 1), min(size, int(math.ceil(uv[:, 1].max())) + 1)
    if u0 >= u1 or v0 >= v1:
        return False
    # Accumulator pixel (u0 + x, v0 + y) -> map -> layer pixel.
    box_T_acc = np.array([[1.0, 0.0, u0], [0.0, 1.0, v0], [0.0, 0.0, 1.0]])
    m = (lay_T_map @ np.linalg.inv(acc_T_map) @ box_T_acc)[:2]
    if layer.name == "markings":
        seen = finite.astype(np.float32)
        filled = np.where(finite, values, np.float32(0.0))  # float32 throughout (a 0.0 would make it float64)
        num = _warp(filled, m, (u1 - u0, v1 - v0), cv2.INTER_LINEAR)
        den = _warp(seen, m, (u1 - u0, v1 - v0), cv2.INTER_LINEAR)
        ok = den > 0.5
        if not ok.any():
            return False
        w = _weights(world.layers["markings_n"][v0:v1, u0:u1], ok)
        dst = world.layers["markings"][v0:v1, u0:u1]
        obs = np.clip(num / np.maximum(den, np.float32(1e-6)), 0.0, 1.0)
        dst += w * (obs - dst)
        return True
    if layer.name == "semantics":
        cls = np.where(finite, np.round(values), np.float32(0.0))
        warped = _warp(cls, m, (u1 - u0, v1 - v0), cv2.INTER_NEAREST)
        ok = (warped >= 1) & (warped <= 255)
        if not ok.any():
            return False
        w = _weights(world.layers["semantics_n"][v0:v1, u0:u1], ok)
        keep = np.float32(1.0) - w
        for name, k in SEMANTIC_CHANNELS:  # dst <- (1 - w) dst + w [class == k]
            dst = world.layers[name][v0:v1, u0:u1]
            cv2.multiply(dst, keep, dst=dst)
            cv2.add(dst, w, dst=dst, mask=(warped == k).view(np.uint8))
        return True
    return False


def _weights(count: AnyArray, ok: AnyArray) -> AnyArray:
    """Bump the counts of the ``ok`` cells (``count`` is a layer view); weights 1 / count there, 0 elsewhere."""
    mask = ok.view(np.uint8)
    bumped = np.minimum(count + np.float32(1.0), np.float32(MEAN_CAP))
    np.copyto(count, bumped, where=ok)
    w = np.zeros(count.shape, np.float32)
    cv2.divide(1.0, bumped, dst=w)  # 1 / n with n >= 1
    return np.asarray(cv2.bitwise_and(w, w, mask=mask))


def _warp(src: AnyArray, m: FloatArray, dsize: tuple[int, int], interp: int) -> AnyArray:
    return np.asarray(
        cv2.warpAffine(
            src, m, dsize, flags=interp | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0
        )
    )
