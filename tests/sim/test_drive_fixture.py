"""A tiny hand-built town (HDMap + Scene) for the drive, lidar and camera tests, independent of sim/world.py.

A grid of ``nx`` x ``ny`` junctions ``spacing_m`` apart, two-way single-lane roads (3.5 m lanes), connector
lanelets through every junction (straight, left, right), a stop line at the end of every approach (stop signs, or
traffic lights with ``lights=True``), paint of visibility ``visibility`` on the stop lines, sidewalks and grass.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from mapcheck.geo import MapFrame
from mapcheck.hdmap.model import HDMap, Intersection, Lanelet, RegulatoryElement, StopLine
from mapcheck.sim.scene import Material, Scene

LANE_W = 3.5
SETBACK = 9.0


def _offset(xy: np.ndarray, d: float) -> np.ndarray:
    t = np.gradient(xy, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    n = np.column_stack([-t[:, 1], t[:, 0]])  # left normal
    return xy + d * n


def _bezier(p0: np.ndarray, p1: np.ndarray, p2: np.ndarray, n: int = 12) -> np.ndarray:
    t = np.linspace(0, 1, n)[:, None]
    return (1 - t) ** 2 * p0 + 2 * (1 - t) * t * p1 + t**2 * p2


def grid_town(nx: int = 2, ny: int = 2, spacing_m: float = 80.0, lights: bool = False,
              visibility: float = 1.0, min_approaches: int = 3) -> HDMap:
    """The lane map of a small grid town (junction (i, j) at (i * spacing, j * spacing))."""
    nodes = {(i, j): np.array([i * spacing_m, j * spacing_m]) for i in range(nx) for j in range(ny)}
    edges = []
    for (i, j) in nodes:
        for di, dj in ((1, 0), (0, 1)):
            if (i + di, j + dj) in nodes:
                edges += [((i, j), (i + di, j + dj)), ((i + di, j + dj), (i, j))]
    lanelets: dict[int, Lanelet] = {}
    ids = itertools.count(1000)
    lane_of: dict[tuple[tuple[int, int], tuple[int, int]], int] = {}
    for a, b in edges:
        pa, pb = nodes[a], nodes[b]
        u = (pb - pa) / np.linalg.norm(pb - pa)
        c = np.linspace(pa + u * SETBACK, pb - u * SETBACK, 12)
        c = _offset(c, -LANE_W / 2)
        lid = next(ids)
        lanelets[lid] = Lanelet(lid, _offset(c, LANE_W / 2), _offset(c, -LANE_W / 2), next(ids), next(ids))
        lane_of[(a, b)] = lid
    succ: dict[int, list[int]] = {lid: [] for lid in lanelets}
    pred: dict[int, list[int]] = {lid: [] for lid in lanelets}
    approaches: dict[tuple[int, int], list[int]] = {n: [] for n in nodes}
    through: dict[tuple[int, int], list[int]] = {n: [] for n in nodes}
    for (a, b), lin in list(lane_of.items()):
        outs = [(b2, c2) for (b2, c2) in lane_of if b2 == b and c2 != a]
        if not outs:
            continue
        approaches[b].append(lin)
        for key in outs:
            lout = lane_of[key]
            p0 = lanelets[lin].centerline_m[-1]
            p2 = lanelets[lout].centerline_m[0]
            d0 = p0 - lanelets[lin].centerline_m[-2]
            d0 /= np.linalg.norm(d0)
            d2 = lanelets[lout].centerline_m[1] - p2
            d2 /= np.linalg.norm(d2)
            # control point: intersection of the two tangents (straight: midpoint)
            m = np.array([d0, -d2]).T
            if abs(np.linalg.det(m)) < 1e-6:
                p1 = 0.5 * (p0 + p2)
            else:
                tt = np.linalg.solve(m, p2 - p0)
                p1 = p0 + tt[0] * d0
            c = _bezier(p0, p1, p2)
            lid = next(ids)
            lanelets[lid] = Lanelet(lid, _offset(c, LANE_W / 2), _offset(c, -LANE_W / 2), next(ids), next(ids))
            succ[lin].append(lid)
            succ[lid] = [lout]
            pred[lid] = [lin]
            pred[lout].append(lid)
            through[b].append(lid)
    stop_lines: dict[int, StopLine] = {}
    regs: dict[int, RegulatoryElement] = {}
    inters: dict[str, Intersection] = {}
    for n, lins in approaches.items():
        if len(lins) < min_approaches:
            continue  # corners of the grid stay uncontrolled
        iid = f"j{n[0]}_{n[1]}"
        sl_ids = []
        for lin in lins:
            lt = lanelets[lin]
            sid, rid = next(ids), next(ids)
            sub = "traffic_light" if lights else "traffic_sign"
            regs[rid] = RegulatoryElement(rid, sub, {"subtype": sub}, (("way", "ref_line", sid),))
            hd = math.atan2(*(lt.centerline_m[-1] - lt.centerline_m[-2])[::-1])
            stop_lines[sid] = StopLine(sid, lt.end_m.copy(), {"type": "stop_line", "visibility": str(visibility)},
                                       regulatory_element_ids=(rid,), lanelet_ids=(lin,), heading_rad=hd,
                                       intersection_id=iid)
            lanelets[lin] = Lanelet(lin, lt.left_m, lt.right_m, lt.left_id, lt.right_id,
                                    regulatory_element_ids=(rid,))
            sl_ids.append(sid)
        inters[iid] = Intersection(iid, tuple(sl_ids), tuple(lins), nodes[n].copy())
    lanelets = {
        lid: Lanelet(lt.id, lt.left_m, lt.right_m, lt.left_id, lt.right_id, lt.tags, lt.regulatory_element_ids,
                     tuple(succ.get(lid, ())), tuple(pred.get(lid, ())))
        for lid, lt in lanelets.items()
    }
    return HDMap("grid_town", MapFrame.transverse_mercator(48.1, 11.5), stop_lines, lanelets, regs, inters)


def town_scene(hdmap: HDMap, resolution_m: float = 0.1, visibility: float = 1.0, margin_m: float = 30.0,
               buildings: bool = True) -> Scene:
    """Ground raster (asphalt lanes, concrete sidewalks, grass), stop-line paint and a few buildings."""
    x0, y0, x1, y1 = hdmap.bounds_m
    origin = np.array([x0 - margin_m, y0 - margin_m])
    w = int(math.ceil((x1 - x0 + 2 * margin_m) / resolution_m))
    h = int(math.ceil((y1 - y0 + 2 * margin_m) / resolution_m))
    material = np.full((h, w), Material.GRASS, np.uint8)
    paint = np.zeros((h, w), np.uint8)
    ground = np.zeros((h, w), np.float32)
    yy, xx = np.mgrid[0:h, 0:w]
    px = origin[0] + (xx + 0.5) * resolution_m
    py = origin[1] + (yy + 0.5) * resolution_m
    road = np.zeros((h, w), bool)
    from shapely import contains_xy
    from shapely.geometry import Polygon
    from shapely.ops import unary_union
    polys = [Polygon(np.vstack([lt.left_m, lt.right_m[::-1]])).buffer(0.3) for lt in hdmap.lanelets.values()]
    area = unary_union(polys)
    road = contains_xy(area, px, py)
    side = contains_xy(area.buffer(2.5), px, py) & ~road
    material[road] = Material.ASPHALT
    material[side] = Material.CONCRETE
    ground[side] = 0.15
    for sl in hdmap.stop_line_list():
        band = sl.geometry.buffer(0.25, cap_style="flat")
        paint[contains_xy(band, px, py)] = int(round(255 * visibility))
    boxes = []
    if buildings:
        for (cx, cy) in ((40.0, 40.0), (-25.0, 40.0), (40.0, -25.0)):
            boxes.append([cx, cy, 0.0, 20.0, 16.0, 0.0, 12.0, float(Material.BUILDING)])
    return Scene(origin, resolution_m, material, paint, ground, np.array(boxes).reshape(-1, 8), np.zeros((0, 5)))


def test_grid_town_is_connected() -> None:
    m = grid_town(3, 3)
    assert m.stop_lines and m.intersections
    for lt in m.lanelets.values():
        assert lt.successors, f"lanelet {lt.id} is a dead end"
        for s in lt.successors:
            assert np.linalg.norm(m.lanelets[s].centerline_m[0] - lt.centerline_m[-1]) < 0.05
