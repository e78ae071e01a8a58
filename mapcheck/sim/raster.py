"""World -> Scene rasterization with OpenCV (fillPoly / polylines, sub-pixel via ``shift``).

Memory: material (uint8) + paint (uint8) + ground_z_m (float16) = 4 bytes per cell, e.g. a 1 km x 1 km town
at 0.1 m is 10k x 10k = 400 MB; larger than 200M cells is refused: pass ``bounds_m`` to crop or a coarser
``resolution_m``. Cell (r, c) covers
map x in [x0 + c*res, x0 + (c+1)*res), y likewise with rows growing north (Scene's convention).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import cv2
import numpy as np

from mapcheck.errors import InputError
from mapcheck.sim.scene import Material, Scene
from mapcheck.typing import FloatArray

if TYPE_CHECKING:
    from mapcheck.sim.world import PaintMark, World

MATERIALS = {"asphalt": Material.ASPHALT, "concrete": Material.CONCRETE, "grass": Material.GRASS, "soil": Material.SOIL}
_SHIFT = 4
_SCALE = float(1 << _SHIFT)
MAX_CELLS = 200_000_000
CAR_HEIGHT_M = 1.5
POLE_SIZE_M = 0.25
CROWN_BASE_M = 2.5
TRUNK_RADIUS_M = 0.18


def _px(xy: FloatArray, origin: FloatArray, res: float) -> np.ndarray:
    """Map points -> cv2 fixed-point pixel coordinates (pixel centres at integer + 0.5 cells)."""
    p = (np.asarray(xy, dtype=np.float64) - origin) / res - 0.5
    return np.round(p * _SCALE).astype(np.int32)


def dash_segments(xy: FloatArray, on_m: float, off_m: float) -> list[FloatArray]:
    """Split a polyline into dashes of ``on_m`` separated by ``off_m`` (arc length from its start)."""
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    period = on_m + off_m
    starts = np.arange(0.0, s[-1], period)
    out = []
    for a in starts:
        b = min(a + on_m, s[-1])
        if b - a < 0.05:
            continue
        inner = s[(s > a) & (s < b)]
        t = np.concatenate([[a], inner, [b]])
        out.append(np.column_stack([np.interp(t, s, xy[:, 0]), np.interp(t, s, xy[:, 1])]))
    return out


def _quads(xy: FloatArray, width_m: float) -> list[FloatArray]:
    """One rectangle per segment of a polyline, ``width_m`` wide, flat caps."""
    quads = []
    for p, q in zip(xy[:-1], xy[1:], strict=True):
        d = q - p
        n = np.array([-d[1], d[0]]) / max(float(np.hypot(*d)), 1e-12) * (width_m / 2)
        quads.append(np.array([p + n, q + n, q - n, p - n]))
    return quads


def _paint(img: np.ndarray, mark: PaintMark, origin: FloatArray, res: float) -> None:
    value = int(np.clip(round(mark.visibility * 255), 0, 255))
    if value == 0:
        return
    if mark.kind in ("stop_line", "zebra"):
        parts = dash_segments(mark.xy_m, *mark.dash_m) if mark.dash_m else [mark.xy_m]
        quads = [q for part in parts for q in _quads(part, mark.width_m)]
        for q in quads:  # separately: overlapping quads in one call would cancel (even-odd)
            cv2.fillPoly(img, [_px(q, origin, res)], value, lineType=cv2.LINE_8, shift=_SHIFT)
        return
    parts = dash_segments(mark.xy_m, *mark.dash_m) if mark.dash_m else [mark.xy_m]
    thickness = max(1, int(round(mark.width_m / res)))
    cv2.polylines(img, [_px(p, origin, res) for p in parts], False, value, thickness, cv2.LINE_8, _SHIFT)


def rasterize(
    world: World, resolution_m: float = 0.1, bounds_m: tuple[float, float, float, float] | None = None
) -> Scene:
    """The Scene of a world inside ``bounds_m`` (default: the whole world) at ``resolution_m``."""
    if not resolution_m > 0:
        raise InputError(f"scene resolution must be positive, got {resolution_m}")
    x0, y0, x1, y1 = bounds_m if bounds_m is not None else world.bounds_m
    w = int(np.ceil((x1 - x0) / resolution_m))
    h = int(np.ceil((y1 - y0) / resolution_m))
    if w <= 0 or h <= 0 or w * h > MAX_CELLS:
        raise InputError(
            f"scene of {w} x {h} cells is empty or too large", hint="crop with bounds_m or use a coarser resolution_m"
        )
    origin = np.array([x0, y0], dtype=np.float64)
    # surface index raster: 0 = default ground, k = surfaces[k-1]
    idx = np.zeros((h, w), dtype=np.uint8)
    mats = [MATERIALS.get(world.default_ground, Material.GRASS)]
    zs = [world.default_ground_z_m]
    for k, surf in enumerate(world.surfaces[:254], start=1):
        mats.append(MATERIALS.get(surf.material, Material.SOIL))
        zs.append(surf.z_m)
        for poly in surf.polygons:
            cv2.fillPoly(idx, [_px(r, origin, resolution_m) for r in poly], k, lineType=cv2.LINE_8, shift=_SHIFT)
    material = np.asarray(np.array(mats, dtype=np.uint8)[idx], dtype=np.uint8)
    ground_z = np.array(zs, dtype=np.float16)[idx]
    del idx
    paint = np.zeros((h, w), dtype=np.uint8)
    for mark in world.paint:
        lo, hi = mark.xy_m.min(axis=0) - mark.width_m, mark.xy_m.max(axis=0) + mark.width_m
        if lo[0] > x1 or lo[1] > y1 or hi[0] < x0 or hi[1] < y0:
            continue  # outside the crop
        _paint(paint, mark, origin, resolution_m)
    return Scene(
        origin_m=origin,
        resolution_m=float(resolution_m),
        material=material,
        paint=paint,
        ground_z_m=ground_z,
        boxes=scene_boxes(world),
        cylinders=scene_cylinders(world),
    )


def scene_boxes(world: World) -> FloatArray:
    """(N, 8) boxes: buildings, parked cars, poles and tree crowns (cx, cy, yaw, length, width, z0, z1, material)."""
    rows = []
    b = world.buildings
    if len(b):
        rows.append(np.column_stack([b[:, :5], np.zeros(len(b)), b[:, 5], np.full(len(b), float(Material.BUILDING))]))
    c = world.parked_cars
    if len(c):
        rows.append(
            np.column_stack(
                [c[:, :5], np.zeros(len(c)), np.full(len(c), CAR_HEIGHT_M), np.full(len(c), float(Material.VEHICLE))]
            )
        )
    p = world.poles
    if len(p):
        n = len(p)
        rows.append(
            np.column_stack(
                [
                    p[:, :2],
                    np.zeros(n),
                    np.full(n, POLE_SIZE_M),
                    np.full(n, POLE_SIZE_M),
                    np.zeros(n),
                    p[:, 2],
                    np.full(n, float(Material.METAL)),
                ]
            )
        )
    t = world.trees
    if len(t):
        n = len(t)
        yaw = (np.arange(n) * 0.7) % np.pi
        rows.append(
            np.column_stack(
                [
                    t[:, :2],
                    yaw,
                    1.6 * t[:, 2],
                    1.6 * t[:, 2],
                    np.full(n, CROWN_BASE_M),
                    t[:, 3],
                    np.full(n, float(Material.VEGETATION)),
                ]
            )
        )
    return np.concatenate(rows) if rows else np.zeros((0, 8))


def scene_cylinders(world: World) -> FloatArray:
    """(M, 5) tree trunks (cx, cy, radius, z_max, material)."""
    t = world.trees
    n = len(t)
    if n == 0:
        return np.zeros((0, 5))
    return np.column_stack(
        [
            t[:, :2],
            np.full(n, TRUNK_RADIUS_M),
            np.minimum(t[:, 3], CROWN_BASE_M + 0.5),
            np.full(n, float(Material.VEGETATION)),
        ]
    )
