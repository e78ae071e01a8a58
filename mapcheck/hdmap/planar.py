"""Polyline geometry in numpy for map loading, computed as GEOS (shapely) computes it, so shapely stays unimported.

``line_length``, ``interpolate`` and ``project`` follow GEOS's arithmetic step by step (the same floats);
``segments_intersect`` is the exact predicate (float orientation with an error bound, exact rationals where
the bound cannot decide), which GEOS's robust predicates also compute. ``BoxIndex`` and ``box_pairs`` find the
candidates an STRtree would, by sorting on x. tests/hdmap/test_planar.py checks each against shapely.
"""

from __future__ import annotations

import math

import numpy as np

from mapcheck.typing import BoolArray, FloatArray, IntArray

_ORIENT_REL_ERR = 1e-15  # > Shewchuk's bound (3 + 16 eps) eps on |det| relative to |l| + |r|


def line_length(xy: FloatArray) -> float:
    """Length of a polyline, summed segment by segment (GEOS ``Length::ofLine``)."""
    total = 0.0
    pts = xy.tolist()
    for (x0, y0), (x1, y1) in zip(pts, pts[1:], strict=False):
        dx, dy = x1 - x0, y1 - y0
        total += math.sqrt(dx * dx + dy * dy)
    return total


def interpolate(xy: FloatArray, fraction: float) -> FloatArray:
    """The point at ``fraction`` of the length along a polyline (shapely ``interpolate(f, normalized=True)``)."""
    pts = xy.tolist()
    target = fraction * line_length(xy)
    if target > 0.0:
        total = 0.0
        for (x0, y0), (x1, y1) in zip(pts, pts[1:], strict=False):
            dx, dy = x1 - x0, y1 - y0
            seg = math.sqrt(dx * dx + dy * dy)
            if total + seg > target:
                frac = (target - total) / seg
                if frac <= 0.0:
                    return np.array([x0, y0])
                return np.array([x1, y1]) if frac >= 1.0 else np.array([dx * frac + x0, dy * frac + y0])
            total += seg
        return np.array(pts[-1], dtype=np.float64)
    return np.array(pts[0], dtype=np.float64)


def _point_segment_distance(px: float, py: float, ax: float, ay: float, bx: float, by: float) -> float:
    """GEOS ``Distance::pointToSegment``."""
    if ax == bx and ay == by:
        return math.sqrt((px - ax) * (px - ax) + (py - ay) * (py - ay))
    len2 = (bx - ax) * (bx - ax) + (by - ay) * (by - ay)
    r = ((px - ax) * (bx - ax) + (py - ay) * (by - ay)) / len2
    if r <= 0.0:
        return math.sqrt((px - ax) * (px - ax) + (py - ay) * (py - ay))
    if r >= 1.0:
        return math.sqrt((px - bx) * (px - bx) + (py - by) * (py - by))
    s = ((ay - py) * (bx - ax) - (ax - px) * (by - ay)) / len2
    return abs(s) * math.sqrt(len2)


def point_line_distances(points: FloatArray, xy: FloatArray) -> FloatArray:
    """(N,) distance of each of (N, 2) points to a polyline: GEOS's per-segment formula, the least over segments."""
    px, py = points[:, :1], points[:, 1:2]
    ax, ay, bx, by = xy[:-1, 0], xy[:-1, 1], xy[1:, 0], xy[1:, 1]
    len2 = (bx - ax) * (bx - ax) + (by - ay) * (by - ay)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = ((px - ax) * (bx - ax) + (py - ay) * (by - ay)) / len2
        s = ((ay - py) * (bx - ax) - (ax - px) * (by - ay)) / len2
    to_a = np.sqrt((px - ax) * (px - ax) + (py - ay) * (py - ay))
    to_b = np.sqrt((px - bx) * (px - bx) + (py - by) * (py - by))
    d = np.where(r <= 0.0, to_a, np.where(r >= 1.0, to_b, np.abs(s) * np.sqrt(len2)))
    d = np.where((ax == bx) & (ay == by), to_a, d)
    return np.asarray(d.min(axis=1), dtype=np.float64)


def project(xy: FloatArray, point: FloatArray) -> float:
    """Distance along a polyline to the point nearest ``point`` (shapely ``project``, GEOS ``LengthIndexOfPoint``)."""
    px, py = float(point[0]), float(point[1])
    pts = xy.tolist()
    best, measure, start = math.inf, -1.0, 0.0
    for (x0, y0), (x1, y1) in zip(pts, pts[1:], strict=False):
        dist = _point_segment_distance(px, py, x0, y0, x1, y1)
        dx, dy = x1 - x0, y1 - y0
        seg = math.sqrt(dx * dx + dy * dy)
        len2 = dx * dx + dy * dy
        if px == x0 and py == y0:
            factor = 0.0
        elif px == x1 and py == y1:
            factor = 1.0
        else:
            factor = ((px - x0) * dx + (py - y0) * dy) / len2 if len2 > 0.0 else math.nan
        at = start if factor <= 0.0 else start + factor * seg if factor <= 1.0 else start + seg
        if dist < best and at > -1.0:
            best, measure = dist, at
        start += seg
    return measure


def _orientation(a: FloatArray, b: FloatArray, c: FloatArray) -> IntArray:
    """(K,) sign of the turn a -> b -> c (+1 left, -1 right, 0 collinear), exact for any doubles."""
    left = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1])
    right = (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    det = left - right
    sign = np.sign(det).astype(np.int64)
    zero = ((b[:, 0] == a[:, 0]) | (c[:, 1] == a[:, 1])) & ((b[:, 1] == a[:, 1]) | (c[:, 0] == a[:, 0]))  # exact 0
    unsure = np.flatnonzero((np.abs(det) <= _ORIENT_REL_ERR * (np.abs(left) + np.abs(right))) & ~zero)
    if len(unsure):
        from fractions import Fraction
    for k in unsure:
        ax, ay, bx, by, cx, cy = (Fraction(float(v)) for v in (a[k, 0], a[k, 1], b[k, 0], b[k, 1], c[k, 0], c[k, 1]))
        exact = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
        sign[k] = (exact > 0) - (exact < 0)
    return sign


def _in_box(a: FloatArray, b: FloatArray, c: FloatArray) -> BoolArray:
    """(K,) whether c lies in the bounding box of segment a-b (closed)."""
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    return np.asarray(((lo <= c) & (c <= hi)).all(axis=1), dtype=np.bool_)


def segments_intersect(p1: FloatArray, p2: FloatArray, q1: FloatArray, q2: FloatArray) -> BoolArray:
    """(K,) whether segment p1-p2 and segment q1-q2 share a point (touching and zero-length segments included)."""
    o1, o2 = _orientation(p1, p2, q1), _orientation(p1, p2, q2)
    o3, o4 = _orientation(q1, q2, p1), _orientation(q1, q2, p2)
    hit: BoolArray = (o1 * o2 < 0) & (o3 * o4 < 0)
    for o, a, b, c in ((o1, p1, p2, q1), (o2, p1, p2, q2), (o3, q1, q2, p1), (o4, q1, q2, p2)):
        hit = np.logical_or(hit, (o == 0) & _in_box(a, b, c))
    return hit


def bounds(xy: FloatArray) -> FloatArray:
    """(4,) min x, min y, max x, max y of (K, 2) points."""
    return np.concatenate([xy.min(axis=0), xy.max(axis=0)])


class BoxIndex:
    """Boxes sorted by min x: the boxes that meet a query box, as an STRtree's envelope query finds them."""

    def __init__(self, boxes: FloatArray) -> None:
        b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
        self._order = np.argsort(b[:, 0], kind="stable")
        self._boxes = b[self._order]
        self._width = float((b[:, 2] - b[:, 0]).max()) if len(b) else 0.0

    def query(self, box: FloatArray, pad: float = 0.0) -> IntArray:
        """Indices (ascending) of the boxes that meet ``box`` grown by ``pad`` on every side."""
        x0, y0, x1, y1 = float(box[0]) - pad, float(box[1]) - pad, float(box[2]) + pad, float(box[3]) + pad
        lo = int(np.searchsorted(self._boxes[:, 0], x0 - self._width, side="left"))
        hi = int(np.searchsorted(self._boxes[:, 0], x1, side="right"))
        w = self._boxes[lo:hi]
        ok = (w[:, 2] >= x0) & (w[:, 1] <= y1) & (w[:, 3] >= y0)
        return np.sort(self._order[lo:hi][ok])


def box_pairs(boxes: FloatArray) -> tuple[IntArray, IntArray]:
    """All pairs (i, j), i != j, once each, of (N, 4) boxes that meet (closed): a sweep along x."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    order = np.argsort(b[:, 0], kind="stable")
    s = b[order]
    n = len(s)
    hi = np.searchsorted(s[:, 0], s[:, 2], side="right")  # sorted i meets in x the sorted j in (i, hi)
    counts = np.maximum(hi - np.arange(n) - 1, 0)
    i = np.repeat(np.arange(n), counts)
    j = i + 1 + np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)
    ok = (s[i, 1] <= s[j, 3]) & (s[j, 1] <= s[i, 3])
    return order[i[ok]], order[j[ok]]


def near_pairs(a: FloatArray, b: FloatArray, dist: float) -> tuple[IntArray, IntArray]:
    """Indices (i, j) of the points a[i], b[j] at most ``dist`` apart (as GEOS measures: sqrt(dx^2 + dy^2))."""
    order = np.argsort(b[:, 0], kind="stable")
    bx = b[order, 0]
    lo = np.searchsorted(bx, a[:, 0] - dist, side="left")
    counts = np.searchsorted(bx, a[:, 0] + dist, side="right") - lo
    i = np.repeat(np.arange(len(a)), counts)
    j = order[np.repeat(lo, counts) + np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)]
    dx, dy = a[i, 0] - b[j, 0], a[i, 1] - b[j, 1]
    ok = np.sqrt(dx * dx + dy * dy) <= dist
    return i[ok], j[ok]


def intersecting_pairs(lines: list[FloatArray], group: list[int]) -> set[tuple[int, int]]:
    """Pairs (i, j), i < j, of polylines of different ``group`` that share a point.

    As shapely's prepared ``intersects`` (what an STRtree query uses): a line of zero length counts as its point.
    """
    if not lines:
        return set()
    line = np.concatenate([np.full(len(xy) - 1, k) for k, xy in enumerate(lines)])
    p1 = np.concatenate([xy[:-1] for xy in lines])
    p2 = np.concatenate([xy[1:] for xy in lines])
    si, sj = box_pairs(np.hstack([np.minimum(p1, p2), np.maximum(p1, p2)]))
    g = np.asarray(group)[line]
    keep = g[si] != g[sj]
    si, sj = si[keep], sj[keep]
    hit = segments_intersect(p1[si], p2[si], p1[sj], p2[sj])
    li, lj = line[si[hit]], line[sj[hit]]
    return {(int(x), int(y)) for x, y in zip(np.minimum(li, lj), np.maximum(li, lj), strict=True)}


def _crossing_point(p1: FloatArray, p2: FloatArray, q1: FloatArray, q2: FloatArray) -> tuple[float, float]:
    """The crossing of two segments that cross properly (GEOS ``Intersection::intersection``, conditioned)."""
    mx = (max(min(p1[0], p2[0]), min(q1[0], q2[0])) + min(max(p1[0], p2[0]), max(q1[0], q2[0]))) / 2.0
    my = (max(min(p1[1], p2[1]), min(q1[1], q2[1])) + min(max(p1[1], p2[1]), max(q1[1], q2[1]))) / 2.0
    ax, ay, bx, by = p1[0] - mx, p1[1] - my, p2[0] - mx, p2[1] - my
    cx, cy, dx, dy = q1[0] - mx, q1[1] - my, q2[0] - mx, q2[1] - my
    px, py, pw = ay - by, bx - ax, ax * by - bx * ay
    qx, qy, qw = cy - dy, dx - cx, cx * dy - dx * cy
    w = px * qy - qx * py
    return float((py * qw - qy * pw) / w + mx), float((qx * pw - px * qw) / w + my)


def intersection_centroid(a: FloatArray, b: FloatArray) -> FloatArray | None:
    """Centroid of the intersection of two polylines (shapely ``a.intersection(b).centroid``); None if it is empty.

    Where the lines overlap, the centroid is that of the overlaps (weighted by length), else that of the points.
    A line of zero length meets nothing. Overlaps are merged along each segment of ``a``: a line ``a`` that
    retraces itself is outside what this computes as GEOS does.
    """
    if line_length(a) == 0.0 or line_length(b) == 0.0:
        return None
    ia, ib = np.divmod(np.arange((len(a) - 1) * (len(b) - 1)), len(b) - 1)
    hit = np.flatnonzero(segments_intersect(a[ia], a[ia + 1], b[ib], b[ib + 1]))
    if not len(hit):
        return None
    p1, p2, q1, q2 = a[ia[hit]], a[ia[hit] + 1], b[ib[hit]], b[ib[hit] + 1]
    # An end of one segment on the other (orientation 0, inside its box) is the intersection point, or with two
    # such distinct points of collinear segments the ends of their overlap; else the segments cross properly.
    ends = ((q1, p1, p2), (q2, p1, p2), (p1, q1, q2), (p2, q1, q2))
    on = [(_orientation(s0, s1, e) == 0) & _in_box(s0, s1, e) for e, s0, s1 in ends]
    points: set[tuple[float, float]] = set()
    overlaps: dict[int, list[tuple[tuple[float, float], tuple[float, float]]]] = {}
    for k in range(len(hit)):
        at = sorted({(float(e[k, 0]), float(e[k, 1])) for (e, _, _), ok in zip(ends, on, strict=True) if ok[k]})
        if not at:
            points.add(_crossing_point(p1[k], p2[k], q1[k], q2[k]))
        elif len(at) == 1:
            points.add(at[0])
        else:  # an overlap: sorted, its ends are the first and the last point
            overlaps.setdefault(int(ia[hit[k]]), []).append((at[0], at[-1]))
    total = sx = sy = 0.0
    for pieces in overlaps.values():
        merged: list[list[tuple[float, float]]] = []
        for lo, hi in sorted(pieces):  # collinear pieces along one segment: their union
            if merged and lo <= merged[-1][1]:
                merged[-1][1] = max(merged[-1][1], hi)
            else:
                merged.append([lo, hi])
        for (x0, y0), (x1, y1) in merged:
            seg = math.sqrt((x1 - x0) * (x1 - x0) + (y1 - y0) * (y1 - y0))
            total, sx, sy = total + seg, sx + seg * (x0 + x1) / 2.0, sy + seg * (y0 + y1) / 2.0
    if total > 0.0:
        return np.array([sx / total, sy / total])
    xs, ys = zip(*sorted(points), strict=True)
    return np.array([sum(xs) / len(xs), sum(ys) / len(ys)])
