"""hdmap/planar.py against shapely (GEOS): the same floats, the same predicates, the same map topology."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, Point

from mapcheck.hdmap import planar
from mapcheck.hdmap.intersections import group_intersections
from mapcheck.hdmap.lanelet2 import STOP_END_TOLERANCE_M, load_lanelet2
from mapcheck.hdmap.model import HDMap, StopLine

ROOT = Path(__file__).resolve().parents[2]


def _realdata() -> Path:
    env = os.environ.get("MAPCHECK_REALDATA")
    return Path(env) if env else ROOT.parent / "shared" / "realdata"


REAL_MAPS = sorted(
    [*(_realdata() / "maps").glob("*.osm"), *(_realdata() / "maps" / "train").glob("*.osm"),
     *(ROOT / "maps").glob("*/lanelet2_map.osm")]
)


def _line(rng: np.random.Generator, k: int, scale: float, at: np.ndarray | None = None) -> np.ndarray:
    xy = rng.normal(size=(k, 2)) * scale * 0.01 + (rng.normal(size=2) * scale if at is None else at)
    if rng.random() < 0.2:
        xy[1] = xy[0]  # a repeated point: a zero-length segment
    return xy


def _pairs(rng: np.random.Generator, n: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Random polyline pairs that touch, cross, overlap, sit on a grid (collinear cases) or are degenerate."""
    out = []
    for _ in range(n):
        scale = float(rng.choice([1.0, 100.0, 5000.0]))
        a = _line(rng, int(rng.integers(2, 7)), scale)
        b = _line(rng, int(rng.integers(2, 6)), scale, a[int(rng.integers(0, len(a)))])
        if rng.random() < 0.3:
            b[0] = a[int(rng.integers(0, len(a)))]  # touching at a vertex
        if rng.random() < 0.2:
            a, b = np.round(a), np.round(b)
        if rng.random() < 0.05:
            b = a[::-1].copy()
        if rng.random() < 0.05:
            b = np.concatenate([a[1:3], b])  # retracing part of a
        out.append((a, b))
    return out


def test_length_interpolate_project_and_distance_are_geoss_floats() -> None:
    rng = np.random.default_rng(1)
    for a, _ in _pairs(rng, 3000):
        line = LineString(a)
        assert planar.line_length(a) == line.length
        for f in (0.0, 0.25, 0.5, 1.0):
            p = line.interpolate(f, normalized=True)
            assert planar.interpolate(a, f).tolist() == [p.x, p.y]
        q = a[int(rng.integers(0, len(a)))] if rng.random() < 0.1 else a.mean(axis=0) + rng.normal(size=2)
        assert planar.project(a, q) == line.project(Point(q))
        assert planar.point_line_distances(q[None], a)[0] == line.distance(Point(q))


def test_intersects_is_the_prepared_predicate_an_strtree_uses() -> None:
    rng = np.random.default_rng(2)
    for a, b in _pairs(rng, 6000):
        ia, ib = np.divmod(np.arange((len(a) - 1) * (len(b) - 1)), len(b) - 1)
        mine = bool(planar.segments_intersect(b[ib], b[ib + 1], a[ia], a[ia + 1]).any())
        assert mine == (len(shapely.STRtree([LineString(a)]).query(LineString(b), predicate="intersects")) > 0)


def test_intersection_centroid_is_shapelys() -> None:
    rng = np.random.default_rng(3)
    compared = 0
    for a, b in _pairs(rng, 6000):
        la, lb = LineString(a), LineString(b)
        if not la.is_simple:  # a line that retraces itself: outside what intersection_centroid computes as GEOS
            continue
        hit = la.intersection(lb)
        got = planar.intersection_centroid(a, b)
        assert (got is None) == hit.is_empty
        if got is not None:
            want = np.array(hit.centroid.coords[0])
            assert np.abs(got - want).max() <= 1e-9 * max(1.0, float(np.abs(want).max()))
            compared += 1
    assert compared > 1000


def test_indexes_find_what_brute_force_finds() -> None:
    rng = np.random.default_rng(4)
    pts = np.round(rng.uniform(0, 20, size=(300, 2)), 1)
    other = np.round(rng.uniform(0, 20, size=(200, 2)), 1)
    i, j = planar.near_pairs(pts, other, 0.5)
    d = np.sqrt(((pts[:, None, :] - other[None, :, :]) ** 2).sum(axis=2))
    assert sorted(zip(i.tolist(), j.tolist(), strict=True)) == sorted(zip(*np.nonzero(d <= 0.5), strict=True))
    lo = rng.uniform(0, 20, size=(300, 2))
    boxes = np.hstack([lo, lo + rng.exponential(1.0, size=(300, 2)) * (rng.random((300, 1)) < 0.8)])
    meet = ((boxes[:, None, 0] <= boxes[None, :, 2]) & (boxes[None, :, 0] <= boxes[:, None, 2])
            & (boxes[:, None, 1] <= boxes[None, :, 3]) & (boxes[None, :, 1] <= boxes[:, None, 3]))
    bi, bj = planar.box_pairs(boxes)
    assert sorted(zip(np.minimum(bi, bj).tolist(), np.maximum(bi, bj).tolist(), strict=True)) == [
        (x, y) for x, y in zip(*np.nonzero(np.triu(meet, 1)), strict=True)
    ]
    index = planar.BoxIndex(boxes)
    for k in range(0, 300, 7):
        assert index.query(boxes[k], pad=0.3).tolist() == np.flatnonzero(
            (boxes[:, 0] <= boxes[k, 2] + 0.3) & (boxes[:, 2] >= boxes[k, 0] - 0.3)
            & (boxes[:, 1] <= boxes[k, 3] + 0.3) & (boxes[:, 3] >= boxes[k, 1] - 0.3)
        ).tolist()


def _shapely_stopped(hd: HDMap, sl: StopLine) -> list[int]:
    """The lanelets a stop line stops, as lanelet2.py found them with shapely's STRtrees."""
    ids = sorted(hd.lanelets)
    lts = [hd.lanelets[i] for i in ids]
    line = LineString(sl.xy_m)
    d = sl.xy_m[-1] - sl.xy_m[0]
    line_dir = math.atan2(float(d[1]), float(d[0]))

    def edge(points: list[np.ndarray]) -> list[int]:
        tree, out = shapely.STRtree(shapely.points(points)), []
        for idx in tree.query(line, predicate="dwithin", distance=STOP_END_TOLERANCE_M):
            lt = lts[int(idx)]
            if 0.05 < line.project(tree.geometries[int(idx)]) / max(line.length, 1e-9) < 0.95 and lt.is_road:
                if abs(math.sin(lt.heading_end_rad - line_dir)) > math.sin(math.radians(45)):
                    out.append(lt.id)
        return sorted(out)

    if ending := edge([lt.end_m.mean(axis=0) for lt in lts]):
        return ending
    starting = edge([lt.start_m.mean(axis=0) for lt in lts])
    if preds := sorted({p for i in starting for p in hd.lanelets[i].predecessors}):
        return preds
    if starting:
        return starting
    tree, crossing = shapely.STRtree([LineString(lt.centerline_m) for lt in lts]), []
    for idx in tree.query(line, predicate="intersects"):
        lt, c = lts[int(idx)], lts[int(idx)].centerline_m
        hit = tree.geometries[int(idx)].intersection(line)
        if hit.is_empty or not lt.is_road:
            continue
        k = min(max(int(np.argmin(np.linalg.norm(c - np.array(hit.centroid.coords[0]), axis=1))), 1), len(c) - 1)
        if abs(math.sin(math.atan2(*(c[k] - c[k - 1])[::-1]) - line_dir)) > math.sin(math.radians(45)):
            crossing.append(lt.id)
    return sorted(crossing) or list(sl.referencing_lanelet_ids)


def _shapely_successors(hd: HDMap) -> dict[int, list[int]]:
    ids = sorted(hd.lanelets)
    ends = [hd.lanelets[i].end_m for i in ids]
    starts = [hd.lanelets[i].start_m for i in ids]
    tree = shapely.STRtree(shapely.points([0.5 * (s[0] + s[1]) for s in starts]))
    return {
        a: sorted(ids[int(j)] for j in tree.query(Point(0.5 * (ends[k][0] + ends[k][1])), predicate="dwithin",
                                                   distance=0.1)
                  if ids[int(j)] != a and np.abs(ends[k] - starts[int(j)]).max() < 0.1)
        for k, a in enumerate(ids)
    }


def _shapely_connector_pairs(hd: HDMap) -> tuple[list[np.ndarray], list[int], set[tuple[int, int]]]:
    """The connector centerlines group_intersections tests, their stop lines, and the pairs an STRtree finds."""
    geoms, owner = [], []
    for sid in sorted(hd.stop_lines):
        nxt = {s for lt in hd.stop_lines[sid].lanelet_ids if lt in hd.lanelets for s in hd.lanelets[lt].successors}
        for lt in sorted(nxt):
            geoms.append(hd.lanelets[lt].centerline_m)
            owner.append(sid)
    lines = [LineString(g) for g in geoms]
    tree = shapely.STRtree(lines) if lines else None
    pairs = {
        (min(i, int(j)), max(i, int(j)))
        for i, g in enumerate(lines)
        for j in (tree.query(g, predicate="intersects") if tree is not None else [])
        if owner[int(j)] != owner[i]
    }
    return geoms, owner, pairs


@pytest.mark.parametrize("path", REAL_MAPS, ids=lambda p: p.parent.name if p.name == "lanelet2_map.osm" else p.stem)
def test_real_maps_get_shapelys_topology(path: Path) -> None:
    hd = load_lanelet2(path)
    assert {i: list(lt.successors) for i, lt in hd.lanelets.items()} == _shapely_successors(hd)
    for sl in hd.stop_lines.values():
        assert list(sl.lanelet_ids) == _shapely_stopped(hd, sl)
        p = sl.geometry.interpolate(0.5, normalized=True)
        assert sl.midpoint_m.tolist() == [p.x, p.y]
    geoms, owner, pairs = _shapely_connector_pairs(hd)
    assert planar.intersecting_pairs(geoms, owner) == pairs
    assert group_intersections(hd.stop_lines, hd.lanelets)[0].keys() == hd.intersections.keys()
