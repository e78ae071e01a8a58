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
from dataclasses import dataclass

import cv2
import numpy as np

from mapcheck.geo import SE2, SE3
from mapcheck.grid.accumulator import WorldLayers
from mapcheck.grid.spec import WorldGrid
from mapcheck.logs.types import GroundLayer
from mapcheck.typing import AnyArray, BoolArray, Float32Array, FloatArray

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


@dataclass(frozen=True)
class LayerPrep:
    """A ground layer warped onto the global cell lattice (``WorldGrid`` cells), free of accumulator state.

    ``value`` (H, W) float32 covers global cells ``origin_i .. origin_i + W - 1`` (columns) and ``origin_j ..``
    (rows): the paint likelihood 0..1 (markings) or the class id (semantics) where ``seen``, else 0.
    """

    name: str
    stamp_ns: int
    resolution_m: float
    origin_i: int
    origin_j: int
    value: Float32Array
    seen: BoolArray
    weight: Float32Array | None = None  # per-cell confidence where the layer had one (images), else None


def prepare_ground_layer(layer: GroundLayer, map_T_base: SE3, resolution_m: float) -> LayerPrep | None:
    """The layer resampled to the cells of a ``resolution_m`` lattice that it covers (None: nothing usable)."""
    if layer.name not in ("markings", "semantics"):
        return None
    values = np.asarray(layer.values, dtype=np.float32)
    if values.ndim != 2 or values.size == 0 or not math.isfinite(layer.resolution_m) or layer.resolution_m <= 0:
        return None
    map_T_grid = layer_pose_in_map(layer, map_T_base)
    finite = np.isfinite(values)
    rows_seen, cols_seen = np.flatnonzero(finite.any(axis=1)), np.flatnonzero(finite.any(axis=0))
    if rows_seen.shape[0] == 0:
        return None
    # Only the part the camera saw (a wedge): crop the raster to it and move its origin accordingly.
    r0, r1, c0, c1 = int(rows_seen[0]), int(rows_seen[-1]) + 1, int(cols_seen[0]), int(cols_seen[-1]) + 1
    values, finite = values[r0:r1, c0:c1], finite[r0:r1, c0:c1]
    weight = None if layer.weight is None else np.asarray(layer.weight, dtype=np.float32)[r0:r1, c0:c1]
    map_T_grid = map_T_grid.compose(SE2(c0 * layer.resolution_m, r0 * layer.resolution_m, 0.0))
    lattice_T_map = WorldGrid(resolution_m, 1).pixel_T_map()  # global cell pixels (centres at integers)
    lay_T_map = _layer_pixel_T_map(layer, map_T_grid)
    # Bounding box of the layer in global cell pixels.
    h, w = values.shape
    corners_grid = np.array([[0, 0], [w, 0], [0, h], [w, h]], dtype=np.float64) * layer.resolution_m
    uv = map_T_grid.apply(corners_grid) @ lattice_T_map[:2, :2].T + lattice_T_map[:2, 2]
    u0, v0 = int(math.floor(uv[:, 0].min())), int(math.floor(uv[:, 1].min()))
    u1, v1 = int(math.ceil(uv[:, 0].max())) + 1, int(math.ceil(uv[:, 1].max())) + 1
    # Box pixel (x, y) = global cell pixel (u0 + x, v0 + y) -> map -> layer pixel.
    box_T_lattice = np.array([[1.0, 0.0, u0], [0.0, 1.0, v0], [0.0, 0.0, 1.0]])
    m = (lay_T_map @ np.linalg.inv(lattice_T_map) @ box_T_lattice)[:2]
    value, seen, wcell = _warp_layer(layer.name, values, finite, weight, m, (u1 - u0, v1 - v0))
    if not seen.any():
        return None
    return LayerPrep(layer.name, int(layer.stamp_ns), resolution_m, u0, v0, value.astype(np.float32), seen, wcell)


def _warp_layer(name: str, values: Float32Array, finite: BoolArray, weight: Float32Array | None, m: FloatArray,
                dsize: tuple[int, int]) -> tuple[AnyArray, AnyArray, Float32Array | None]:
    """(value, seen, weight or None) of a layer warped by ``m``.

    Markings bilinear, NaN-aware and weighted by the confidence; class ids by nearest neighbour.
    """
    wcell = None
    if name == "markings":
        filled = np.where(finite, values, np.float32(0.0))  # float32 throughout (a 0.0 would make it float64)
        den = _warp(finite.astype(np.float32), m, dsize, cv2.INTER_LINEAR)
        seen = den > 0.5
        if weight is None:
            num = _warp(filled, m, dsize, cv2.INTER_LINEAR)
            value = np.where(seen, np.clip(num / np.maximum(den, np.float32(1e-6)), 0.0, 1.0), np.float32(0.0))
            return value, seen, None
        wf = np.where(finite, weight, np.float32(0.0)).astype(np.float32)
        num = _warp(filled * wf, m, dsize, cv2.INTER_LINEAR)
        wsum = _warp(wf, m, dsize, cv2.INTER_LINEAR)
        value = np.where(seen, np.clip(num / np.maximum(wsum, np.float32(1e-6)), 0.0, 1.0), np.float32(0.0))
        wcell = np.where(seen, wsum / np.maximum(den, np.float32(1e-6)), np.float32(0.0)).astype(np.float32)
        return value, seen, wcell
    cls = np.where(finite, np.round(values), np.float32(0.0))
    value = _warp(cls, m, dsize, cv2.INTER_NEAREST)
    seen = (value >= 1) & (value <= 255)
    if weight is not None:
        wcell = np.asarray(_warp(np.where(finite, weight, np.float32(0.0)).astype(np.float32), m, dsize,
                                 cv2.INTER_NEAREST), dtype=np.float32)
    return value, seen, wcell


def integrate_ground_layer(
    world: WorldLayers, layer: GroundLayer, map_T_base: SE3, prep: LayerPrep | None = None
) -> bool:
    """Warp one layer into the accumulator; True when it covered any accumulator cell.

    ``prep`` is the layer's ``prepare_ground_layer`` result when another process made it.
    """
    g = world.grid
    if prep is None or (prep.name, prep.stamp_ns, prep.resolution_m) != (layer.name, layer.stamp_ns, g.resolution_m):
        prep = prepare_ground_layer(layer, map_T_base, g.resolution_m)
    return prep is not None and integrate_layer_prep(world, prep)


def integrate_layer_prep(world: WorldLayers, prep: LayerPrep) -> bool:
    """Add a layer already warped onto the cell lattice; True when it covered any accumulator cell."""
    g = world.grid
    # The box's overlap with the accumulator, in accumulator cells and in box cells.
    h, w = prep.value.shape
    u0, v0 = max(0, prep.origin_i - g.origin_i), max(0, prep.origin_j - g.origin_j)
    u1, v1 = min(g.size, prep.origin_i - g.origin_i + w), min(g.size, prep.origin_j - g.origin_j + h)
    if u0 >= u1 or v0 >= v1:
        return False
    bu, bv = u0 - (prep.origin_i - g.origin_i), v0 - (prep.origin_j - g.origin_j)
    ok = prep.seen[bv:bv + v1 - v0, bu:bu + u1 - u0]
    if not ok.any():
        return False
    value = prep.value[bv:bv + v1 - v0, bu:bu + u1 - u0]
    conf = None if prep.weight is None else prep.weight[bv:bv + v1 - v0, bu:bu + u1 - u0]
    if prep.name == "markings":
        wgt = _weights(world.layers["markings_n"][v0:v1, u0:u1], ok, conf)
        dst = world.layers["markings"][v0:v1, u0:u1]
        dst += wgt * (value - dst)
        return True
    wgt = _weights(world.layers["semantics_n"][v0:v1, u0:u1], ok, conf)
    keep = np.float32(1.0) - wgt
    for name, k in SEMANTIC_CHANNELS:  # dst <- (1 - w) dst + w [class == k]
        dst = world.layers[name][v0:v1, u0:u1]
        cv2.multiply(dst, keep, dst=dst)
        cv2.add(dst, wgt, dst=dst, mask=(value == k).view(np.uint8))
    return True


def _weights(count: AnyArray, ok: AnyArray, conf: AnyArray | None = None) -> AnyArray:
    """Bump the counts of the ``ok`` cells (``count`` is a layer view); weights 1 / count there, 0 elsewhere.

    With a confidence per cell the count grows by it and the weight is confidence / count (a weighted mean).
    """
    mask = ok.view(np.uint8)
    if conf is not None:
        c = np.where(ok, np.clip(conf, np.float32(0.0), np.float32(1.0)), np.float32(0.0)).astype(np.float32)
        grown = np.minimum(count + c, np.float32(MEAN_CAP))
        np.copyto(count, grown, where=ok)
        return np.where(ok & (grown > 0), c / np.maximum(grown, np.float32(1e-6)), np.float32(0.0)).astype(np.float32)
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
