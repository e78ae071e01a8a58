"""Static scenery off the road: surfaces (road, sidewalk, grass), buildings, trees, poles and parked cars.

Works from the road surface alone (a shapely geometry in the map frame), so synthetic towns and worlds built
around a real map share it. Candidates are generated along offset rings of the road and filtered with vectorized
shapely predicates; everything is drawn from the caller's seeded generator.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon
from shapely.geometry.base import BaseGeometry

from mapcheck.typing import FloatArray

SIDEWALK_Z_M = 0.12
MEDIAN_Z_M = 0.15


def polygons_of(geom: BaseGeometry) -> list[Polygon]:
    """The polygons of a (multi)polygon or collection, largest first for stable output."""
    if isinstance(geom, Polygon):
        polys = [geom]
    elif isinstance(geom, MultiPolygon):
        polys = list(geom.geoms)
    else:
        polys = [g for g in getattr(geom, "geoms", []) if isinstance(g, Polygon)]
    return sorted((p for p in polys if not p.is_empty), key=lambda p: (-p.area, p.bounds))


def _rings(geom: BaseGeometry) -> list[FloatArray]:
    out = []
    for p in polygons_of(geom):
        for r in [p.exterior, *p.interiors]:
            out.append(np.asarray(r.coords, dtype=np.float64)[:, :2])
    return out


def _samples(ring: FloatArray, rng: np.random.Generator, lo: float, hi: float) -> tuple[FloatArray, FloatArray]:
    """Points along a ring with random spacing in [lo, hi] and unit tangents there."""
    seg = np.linalg.norm(np.diff(ring, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] < hi:
        return np.zeros((0, 2)), np.zeros((0, 2))
    steps = rng.uniform(lo, hi, size=int(s[-1] / lo) + 2)
    t = np.cumsum(steps)
    t = t[t < s[-1] - 0.5 * lo]
    pts = np.column_stack([np.interp(t, s, ring[:, 0]), np.interp(t, s, ring[:, 1])])
    ahead = np.column_stack([np.interp(t + 1.0, s, ring[:, 0]), np.interp(t + 1.0, s, ring[:, 1])])
    tang = ahead - pts
    tang /= np.maximum(np.linalg.norm(tang, axis=1, keepdims=True), 1e-9)
    return pts, tang


def _outward(road: BaseGeometry, pts: FloatArray, tang: FloatArray) -> FloatArray:
    """Unit normals at ring points that point away from the road."""
    n = np.column_stack([-tang[:, 1], tang[:, 0]])
    if len(pts) == 0:
        return n
    d_plus = shapely.distance(road, shapely.points(pts + 1.5 * n))
    d_minus = shapely.distance(road, shapely.points(pts - 1.5 * n))
    return np.asarray(np.where((d_plus >= d_minus)[:, None], n, -n), dtype=np.float64)


def _rects(c: FloatArray, yaw: FloatArray, length: FloatArray, width: FloatArray) -> Any:
    cs, sn = np.cos(yaw), np.sin(yaw)
    corners = []
    for a, b in ((0.5, 0.5), (-0.5, 0.5), (-0.5, -0.5), (0.5, -0.5)):
        dx, dy = a * length, b * width
        corners.append(np.column_stack([c[:, 0] + cs * dx - sn * dy, c[:, 1] + sn * dx + cs * dy]))
    return shapely.polygons(np.stack(corners, axis=1))


def _greedy_disjoint(polys: Any) -> np.ndarray:
    """Keep polygons in order, dropping any that overlaps one already kept."""
    keep = np.ones(len(polys), dtype=bool)
    if len(polys) == 0:
        return keep
    tree = shapely.STRtree(polys)
    left, right = tree.query(polys, predicate="intersects")
    conflicts: dict[int, list[int]] = {}
    for i, j in zip(left.tolist(), right.tolist(), strict=True):
        if i < j:
            conflicts.setdefault(j, []).append(i)
    for j in range(len(polys)):
        if any(keep[i] for i in conflicts.get(j, [])):
            keep[j] = False
    return keep


def place_buildings(
    road: BaseGeometry, bounds: tuple[float, float, float, float], sidewalk_m: float, rng: np.random.Generator
) -> FloatArray:
    """(N, 6) buildings (cx, cy, yaw_rad, length_m, width_m, height_m) along the road at varying setbacks."""
    ring_geom = road.buffer(sidewalk_m + 1.0, quad_segs=4)
    cands_c, cands_yaw, cands_l, cands_w = [], [], [], []
    for ring in _rings(ring_geom):
        pts, tang = _samples(ring, rng, 11.0, 26.0)
        if len(pts) == 0:
            continue
        out = _outward(road, pts, tang)
        chunk = np.floor(np.arange(len(pts)) / 4).astype(int)  # setback varies per few buildings
        setback = rng.uniform(0.5, 12.0, size=chunk.max() + 1)[chunk]
        length = rng.uniform(8.0, 22.0, size=len(pts))
        depth = rng.uniform(8.0, 16.0, size=len(pts))
        cands_c.append(pts + out * (setback + depth / 2)[:, None])
        cands_yaw.append(np.arctan2(tang[:, 1], tang[:, 0]))
        cands_l.append(length)
        cands_w.append(depth)
    if not cands_c:
        return np.zeros((0, 6))
    c, yaw = np.concatenate(cands_c), np.concatenate(cands_yaw)
    length, width = np.concatenate(cands_l), np.concatenate(cands_w)
    polys = _rects(c, yaw, length, width)
    keep_zone = road.buffer(sidewalk_m + 0.8, quad_segs=4)
    box = shapely.box(*bounds)
    ok = ~shapely.intersects(keep_zone, polys) & shapely.within(polys, box)
    idx = np.nonzero(ok)[0]
    keep = _greedy_disjoint(polys[idx])
    idx = idx[keep]
    height = rng.uniform(4.0, 22.0, size=len(c))
    return np.column_stack([c[idx], yaw[idx], length[idx], width[idx], height[idx]])


def place_trees(
    road: BaseGeometry,
    buildings: FloatArray,
    bounds: tuple[float, float, float, float],
    sidewalk_m: float,
    rng: np.random.Generator,
) -> FloatArray:
    """(N, 4) trees (cx, cy, crown_radius_m, height_m) on the verge behind the sidewalk."""
    out = []
    for ring in _rings(road.buffer(sidewalk_m + 1.3, quad_segs=4)):
        pts, _ = _samples(ring, rng, 7.0, 15.0)
        if len(pts):
            out.append(pts[rng.random(len(pts)) < 0.6])
    if not out:
        return np.zeros((0, 4))
    pts = np.concatenate(out)
    radius = rng.uniform(1.2, 3.0, size=len(pts))
    height = rng.uniform(5.0, 12.0, size=len(pts))
    disks = shapely.buffer(shapely.points(pts), radius, quad_segs=3)
    ok = np.asarray(~shapely.intersects(road.buffer(0.5), shapely.points(pts)), dtype=bool)
    ok &= shapely.within(shapely.points(pts), shapely.box(*bounds))
    if len(buildings):
        bpolys = _rects(buildings[:, :2], buildings[:, 2], buildings[:, 3], buildings[:, 4])
        tree = shapely.STRtree(bpolys)
        hit = tree.query(disks, predicate="intersects")[0]
        ok[np.unique(hit)] = False
    return np.asarray(np.column_stack([pts, radius, height])[ok], dtype=np.float64)


def place_poles(road: BaseGeometry, bounds: tuple[float, float, float, float], rng: np.random.Generator) -> FloatArray:
    """(N, 3) street-light poles (cx, cy, height_m) on the sidewalk 0.6 m from the curb."""
    out = []
    for ring in _rings(road.buffer(0.6, quad_segs=4)):
        pts, _ = _samples(ring, rng, 26.0, 36.0)
        if len(pts):
            out.append(pts)
    if not out:
        return np.zeros((0, 3))
    pts = np.concatenate(out)
    pts = pts[shapely.within(shapely.points(pts), shapely.box(*bounds))]
    return np.column_stack([pts, rng.uniform(6.0, 8.0, size=len(pts))])


def place_parked_cars(lines: list[FloatArray], rng: np.random.Generator, fill: float = 0.55) -> FloatArray:
    """(N, 5) parked cars (cx, cy, yaw_rad, length_m, width_m) along parking-strip centrelines."""
    rows = []
    for line in lines:
        seg = np.linalg.norm(np.diff(line, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        t = np.arange(3.0, s[-1] - 3.0, 6.0)
        t = t[rng.random(len(t)) < fill]
        if len(t) == 0:
            continue
        t = t + rng.uniform(-0.4, 0.4, size=len(t))
        p = np.column_stack([np.interp(t, s, line[:, 0]), np.interp(t, s, line[:, 1])])
        q = np.column_stack([np.interp(t + 1.0, s, line[:, 0]), np.interp(t + 1.0, s, line[:, 1])])
        yaw = np.arctan2(q[:, 1] - p[:, 1], q[:, 0] - p[:, 0]) + np.where(rng.random(len(t)) < 0.5, 0.0, math.pi)
        rows.append(np.column_stack([p, yaw, rng.uniform(4.0, 4.9, len(t)), rng.uniform(1.75, 1.95, len(t))]))
    return np.concatenate(rows) if rows else np.zeros((0, 5))
