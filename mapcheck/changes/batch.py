"""Evidence of many frames at once: the map lines each frame sees, and Algorithm 1's matches on tiny inputs.

``EvidenceAccumulator`` (``evidence.py``) associates a handful of map lines with a handful of detections per
frame, where NumPy's per-call cost, not the arithmetic, is what a frame costs. Here a batch of frames is a few
array operations:

- ``visible_lines``: each frame's lines inside the reliable field of view and their ranges. A coarse test (the
  line's midpoint within reach of the ego) leaves the lines that can be in view; on those the test and the
  arithmetic are ``EvidenceAccumulator.in_view``'s, element by element, so the result is bit for bit the same.
- ``assign``: Algorithm 1's greedy matches of every frame, from the pairwise tests of all the batch's pairs.
  ``associate`` forms its dot products with BLAS, whose rounding depends on the matrices' shapes, and
  ``assign`` plainly; the two can differ in the last bits. So a frame whose matches could hinge on that (a
  value within ``TOLERANCE`` times the coordinates' magnitude of a threshold, two candidates that close to
  each other: exact duplicates, say) comes back None, for the caller to run ``associate`` on; every other
  frame gets exactly ``associate``'s matches.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mapcheck.detect.bins import BIN_EDGES_M, bin_index, segment_range_m
from mapcheck.detect.segments import Segment, orientations, segment_frames
from mapcheck.geo import SE2
from mapcheck.grid.spec import GridSpec
from mapcheck.typing import BoolArray, FloatArray, IntArray

N_INTERP = 10  # associate's points per prediction for the mean perpendicular distance
_INTERP = np.linspace(0.0, 1.0, N_INTERP)
TOLERANCE = 1e-9  # relative to the coordinates' magnitude: far above the rounding, far below any real gap
COARSE_SLACK_M = 1.0  # the coarse in-view test errs this far on the side of "maybe in view"
_DET_BLOCK = 256  # detections tested against the map lines at once in ``near_pairs`` (bounds memory)


@dataclass(frozen=True)
class LineTable:
    """Per-line geometry of (N, 2, 2) map-frame lines, computed once, as ``associate`` computes it per call."""

    segs: FloatArray
    origin: FloatArray  # (N, 2) start points
    unit: FloatArray  # (N, 2) unit directions
    length_m: FloatArray  # (N,)
    base_m: FloatArray  # (N,) origin . unit
    normal: FloatArray  # (N, 2) left normals
    offset_m: FloatArray  # (N,) normal . origin
    theta_rad: FloatArray  # (N,) orientations in [0, pi)
    lo: FloatArray  # (N, 2) bounding boxes
    hi: FloatArray
    mid: FloatArray  # (N, 2) midpoints
    scale_m: float  # the largest coordinate magnitude

    @classmethod
    def of(cls, segs: FloatArray) -> LineTable:
        """The table of (N, 2, 2) lines."""
        segs = np.asarray(segs, dtype=np.float64).reshape(-1, 2, 2)
        o, u, length = segment_frames(segs)
        nrm = np.column_stack([-u[:, 1], u[:, 0]])
        return cls(
            segs, o, u, length, np.einsum("nk,nk->n", o, u), nrm, np.einsum("mk,mk->m", nrm, o), orientations(segs),
            segs.min(axis=1), segs.max(axis=1), 0.5 * (segs[:, 0] + segs[:, 1]),
            float(np.abs(segs).max()) if len(segs) else 0.0,
        )


@dataclass(frozen=True)
class LineMeasure:
    """A map line's terms for measuring a detection against it, in Python floats (no NumPy call per detection).

    ``measure`` gives ``line_offsets``'s perpendicular and along offsets and ``signed_angle_deg``, in the same
    floating-point operations (a 2-vector dot product is two products and a sum either way).
    """

    ox: float
    oy: float
    ux: float
    uy: float
    length_m: float
    angle_rad: float

    @classmethod
    def of(cls, seg: FloatArray) -> LineMeasure:
        """The terms of the (2, 2) line ``seg``."""
        o, u, length = segment_frames(seg[None])
        (ox, oy), (ux, uy) = o[0].tolist(), u[0].tolist()
        (x0, y0), (x1, y1) = seg.tolist()
        return cls(ox, oy, ux, uy, float(length[0]), math.atan2(y1 - y0, x1 - x0))

    def measure(self, seg: FloatArray) -> tuple[float, float, float]:
        """(perp_m, along_m, angle_deg) of the (2, 2) ``seg``: its midpoint's offsets and its signed angle."""
        (x0, y0), (x1, y1) = seg.tolist()
        rx, ry = (x0 + x1) / 2 - self.ox, (y0 + y1) / 2 - self.oy
        perp = rx * -self.uy + ry * self.ux
        along = (rx * self.ux + ry * self.uy) - 0.5 * self.length_m
        d = (math.atan2(y1 - y0, x1 - x0) - self.angle_rad + math.pi / 2) % math.pi - math.pi / 2
        return perp, along, math.degrees(d if d != -math.pi / 2 else math.pi / 2)


def _inverse_terms(poses: Sequence[SE2]) -> FloatArray:
    """(F, 4) cos, sin, x, y of each pose's inverse: ``p.inverse().apply``'s terms, in ``SE2.inverse``'s arithmetic."""
    out = []
    for p in poses:
        c, s = math.cos(p.yaw_rad), math.sin(p.yaw_rad)
        yaw = (-p.yaw_rad + math.pi) % (2 * math.pi) - math.pi  # geo._wrap(-yaw)
        out.append((math.cos(yaw), math.sin(yaw), -(c * p.x_m + s * p.y_m), -(-s * p.x_m + c * p.y_m)))
    return np.array(out).reshape(-1, 4)


def visible_lines(
    lines: LineTable, poses: Sequence[SE2], spec: GridSpec, max_range_m: float
) -> tuple[IntArray, IntArray, FloatArray]:
    """(pose index, line index, range_m) of every line in the reliable field of view of each pose.

    Ordered by pose, then line. In view: both end points inside the grid and the closest point nearer than
    ``max_range_m`` (``EvidenceAccumulator.in_view``, with its arithmetic). Such a line's midpoint lies within
    the grid's far corner and within ``max_range_m`` plus half its length of the ego: lines farther (by
    ``COARSE_SLACK_M``) are not transformed at all.
    """
    empty = np.zeros(0, dtype=np.int64)
    if not len(poses) or not len(lines.segs):
        return empty, empty, np.zeros(0)
    ego = np.array([(p.x_m, p.y_m) for p in poses]).reshape(-1, 2)
    corner_m = math.hypot(max(spec.ahead_m, spec.behind_m), spec.side_m)
    reach = np.minimum(corner_m, max_range_m + 0.5 * lines.length_m) + COARSE_SLACK_M
    lo, hi = ego.min(axis=0), ego.max(axis=0)
    sub = np.flatnonzero(np.all((lines.mid >= lo - reach[:, None]) & (lines.mid <= hi + reach[:, None]), axis=1))
    d = lines.mid[sub][None, :, :] - ego[:, None, :]
    pf, ps = np.nonzero(d[..., 0] ** 2 + d[..., 1] ** 2 <= reach[sub][None, :] ** 2)
    line = sub[ps]
    t = _inverse_terms(poses)[pf]
    c, s, x, y = (t[:, k, None] for k in range(4))
    p = lines.segs[line]
    pts = np.stack([c * p[..., 0] - s * p[..., 1] + x, s * p[..., 0] + c * p[..., 1] + y], axis=-1)
    inside = spec.contains(pts.reshape(-1, 2)).reshape(-1, 2).all(axis=1)
    rng = segment_range_m(pts)
    keep = inside & (rng < max_range_m)
    return pf[keep], line[keep], rng[keep]


class PoseIndex:
    """Poses sorted along x, to find those near a place without testing all of them."""

    def __init__(self, poses: Sequence[SE2]) -> None:
        self.poses = list(poses)
        xy = np.array([(p.x_m, p.y_m) for p in self.poses]).reshape(-1, 2)
        self._order = np.argsort(xy[:, 0], kind="stable")
        self._x, self._y = xy[self._order, 0], xy[self._order, 1]

    def near(self, lo: FloatArray, hi: FloatArray, reach_m: float) -> IntArray:
        """Indices (ascending) of the poses within ``reach_m`` of the box ``lo``-``hi`` along both axes."""
        a = int(np.searchsorted(self._x, lo[0] - reach_m, side="left"))
        b = int(np.searchsorted(self._x, hi[0] + reach_m, side="right"))
        y = self._y[a:b]
        return np.sort(self._order[a:b][(y >= lo[1] - reach_m) & (y <= hi[1] + reach_m)])


def line_in_view(
    seg: FloatArray, index: PoseIndex, spec: GridSpec, max_range_m: float
) -> tuple[IntArray, FloatArray]:
    """(pose indices, ascending; ranges) of the poses that have the (2, 2) ``seg`` in the reliable field of view."""
    corner_m = math.hypot(max(spec.ahead_m, spec.behind_m), spec.side_m)
    near = index.near(seg.min(axis=0), seg.max(axis=0), corner_m + COARSE_SLACK_M)
    frame, _, rng = visible_lines(LineTable.of(seg[None]), [index.poses[int(k)] for k in near], spec, max_range_m)
    return near[frame], rng


def detection_array(detections: Sequence[Sequence[Segment]]) -> tuple[FloatArray, IntArray]:
    """(D, 2, 2) every frame's detections in order, and (F + 1,) where each frame's start."""
    counts = np.array([len(d) for d in detections], dtype=np.int64)
    flat = [p for ds in detections for s in ds for p in (s.p_start, s.p_end)]
    det = np.concatenate(flat).reshape(-1, 2, 2) if flat else np.zeros((0, 2, 2))
    return det, np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)


def near_pairs(lines: LineTable, det: FloatArray, reach_m: float) -> tuple[IntArray, IntArray]:
    """(line, detection) pairs whose bounding boxes come within ``reach_m`` plus the detection's length.

    A pair that passes ``associate``'s tests with margin m and distance D has a detection point within D of
    the line's axis (the mean of the distances bounds their least) and one projecting within m of its span,
    the two at most the detection's length apart: ``reach_m`` = m + D leaves out no such pair.
    """
    out_l, out_d = [], []
    for start in range(0, len(det), _DET_BLOCK):
        blk = det[start : start + _DET_BLOCK]
        dlo, dhi = blk.min(axis=1), blk.max(axis=1)
        r = reach_m + np.hypot(blk[:, 1, 0] - blk[:, 0, 0], blk[:, 1, 1] - blk[:, 0, 1]) + 1e-3
        rmax = float(r.max())
        sub = np.flatnonzero(np.all((lines.lo <= dhi.max(axis=0) + rmax) & (lines.hi >= dlo.min(axis=0) - rmax), 1))
        gap = np.maximum(lines.lo[sub][None] - dhi[:, None], dlo[:, None] - lines.hi[sub][None])
        d, s = np.nonzero(np.all(gap <= r[:, None, None], axis=2))
        out_l.append(sub[s])
        out_d.append(d + start)
    if not out_l:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    return np.concatenate(out_l), np.concatenate(out_d)


def _pair_costs(
    lines: LineTable, det: FloatArray, pairs: Pairs, angle_thresh_deg: float, margin_m: float, tol_m: float
) -> tuple[FloatArray, BoolArray]:
    """(cost: distance or inf, unsure) of each pair: ``associate``'s tests (angle, margin, distance), plainly."""
    li, di, max_dist_m = pairs.line, pairs.det, pairs.max_dist_m
    p0, p1 = det[di, 0], det[di, 1]
    u, base = lines.unit[li], lines.base_m[li]
    t0 = u[:, 0] * p0[:, 0] + u[:, 1] * p0[:, 1] - base
    t1 = u[:, 0] * p1[:, 0] + u[:, 1] * p1[:, 1] - base
    t_lo, t_hi = np.minimum(t0, t1), np.maximum(t0, t1)
    nrm, off = lines.normal[li], lines.offset_m[li]
    s0 = p0[:, 0] * nrm[:, 0] + p0[:, 1] * nrm[:, 1] - off
    s1 = p1[:, 0] * nrm[:, 0] + p1[:, 1] * nrm[:, 1] - off
    dist = 0.5 * np.abs(s0 + s1)
    cross = (s0 * s1) < 0
    if np.any(cross):
        d0, d1 = s0[cross], s1[cross]
        dist[cross] = np.abs(d0[:, None] + _INTERP[None, :] * (d1 - d0)[:, None]).mean(axis=1)
    d = np.abs(lines.theta_rad[li] - orientations(det)[di]) % np.pi
    ang = np.degrees(np.minimum(d, np.pi - d))
    end = lines.length_m[li] + margin_m
    ok = (t_hi >= -margin_m) & (t_lo <= end) & (ang < angle_thresh_deg) & (dist <= max_dist_m)
    unsure = (
        (np.abs(t_hi + margin_m) <= tol_m) | (np.abs(t_lo - end) <= tol_m) | (np.abs(dist - max_dist_m) <= tol_m)
        | (np.abs(ang - angle_thresh_deg) <= TOLERANCE)
    )
    return np.where(ok, dist, np.inf), unsure


def _greedy(line: list[int], det: list[int], cost: list[float], tol_m: float) -> dict[int, int] | None:
    """Algorithm 1's loop over candidate pairs sorted by line, then detection; None on a near tie."""
    taken: set[int] = set()
    out: dict[int, int] = {}
    k, n = 0, len(line)
    while k < n:
        this, best_d, best, second = line[k], -1, math.inf, math.inf
        while k < n and line[k] == this:
            if det[k] not in taken:
                if cost[k] < best:
                    second, best, best_d = best, cost[k], det[k]
                elif cost[k] < second:
                    second = cost[k]
            k += 1
        if best_d < 0:
            continue
        if second - best <= tol_m:
            return None
        taken.add(best_d)
        out[this] = best_d
    return out


@dataclass(frozen=True)
class Pairs:
    """(line, detection row) pairs of several associations (``group``), each with the association's distance limit."""

    line: IntArray
    det: IntArray
    group: IntArray
    max_dist_m: FloatArray

    @classmethod
    def join(cls, parts: Sequence[Pairs]) -> Pairs:
        """All pairs of ``parts``, in order."""
        return cls(*(np.concatenate([getattr(p, f) for p in parts]) for f in ("line", "det", "group", "max_dist_m")))


def assign(
    lines: LineTable, det: FloatArray, pairs: Pairs, n_groups: int, angle_thresh_deg: float, margin_m: float
) -> list[dict[int, int] | None]:
    """Algorithm 1's matches {line: detection row} of ``n_groups`` associations; None where rounding could decide.

    ``pairs`` must hold every pair of a group that can pass ``associate``'s tests (``angle_thresh_deg``,
    ``margin_m``, the pair's ``max_dist_m``); a group takes its lines in ascending order (as ``associate`` takes its
    ground truth in input order) and its detections ascending (ties to the lowest).
    """
    out: list[dict[int, int] | None] = [{} for _ in range(n_groups)]
    if not len(pairs.line):
        return out
    li, di, gi = pairs.line, pairs.det, pairs.group
    tol_m = TOLERANCE * max(1.0, lines.scale_m, float(np.abs(det).max()))
    cost, unsure = _pair_costs(lines, det, pairs, angle_thresh_deg, margin_m, tol_m)
    keep = np.flatnonzero(np.isfinite(cost) | unsure)
    order = keep[np.lexsort((di[keep], li[keep], gi[keep]))]
    g, ln, dd, c, u = (a[order].tolist() for a in (gi, li, di, cost, unsure))
    start = 0
    while start < len(g):
        end = start
        while end < len(g) and g[end] == g[start]:
            end += 1
        out[g[start]] = None if any(u[start:end]) else _greedy(ln[start:end], dd[start:end], c[start:end], tol_m)
        start = end
    return out


@dataclass(frozen=True)
class FrameBatch:
    """A batch of frames' lines in view and their detections' matches (frame k's slices by ``*_start[k]``)."""

    det: FloatArray  # (D, 2, 2) the detections, frame by frame
    det_start: list[int]  # (F + 1,)
    vis_start: list[int]  # (F + 1,)
    vis_line: list[int]  # the lines in view, by frame, ascending
    vis_range_m: list[float]
    vis_bin: list[int]
    matches: list[dict[int, int] | None]  # per frame, line in view -> detection row; None: run associate
    near_hidden: list[set[int] | None]  # per frame, detection rows the other lines' association takes; None: run it


def frame_batch(
    lines: LineTable, poses: Sequence[SE2], detections: Sequence[Sequence[Segment]], spec: GridSpec,
    max_range_m: float, angle_thresh_deg: float, search_margin_m: float,
) -> FrameBatch:
    """The lines in view of each frame and Algorithm 1's matches, as ``EvidenceAccumulator`` associates them.

    Lines in view are matched with margin 1 m and distance ``search_margin_m``; the other lines with margin and
    distance 1 m (a detection near a line seen only in part is no new line).
    """
    n_f = len(poses)
    vf, vl, vr = visible_lines(lines, poses, spec, max_range_m)
    det, det_start = detection_array(detections)
    counts = np.diff(det_start)
    n_per = counts[vf]
    first = np.repeat(det_start[vf], n_per)
    offs = np.arange(int(n_per.sum())) - np.repeat(np.cumsum(n_per) - n_per, n_per)
    main = Pairs(np.repeat(vl, n_per), first + offs, np.repeat(vf, n_per), np.full(len(offs), search_margin_m))
    hl, hd = near_pairs(lines, det, 2.0)  # margin + distance of the out-of-view association
    hg = np.repeat(np.arange(n_f), counts)[hd]
    in_view = np.zeros((n_f, len(lines.segs)), dtype=bool)
    in_view[vf, vl] = True
    out = ~in_view[hg, hl]
    hidden = Pairs(hl[out], hd[out], n_f + hg[out], np.full(int(out.sum()), 1.0))  # groups n_f.. : out of view
    both = assign(lines, det, Pairs.join([main, hidden]), 2 * n_f, angle_thresh_deg, 1.0)
    return FrameBatch(
        det, det_start.tolist(), np.searchsorted(vf, np.arange(n_f + 1)).tolist(), vl.tolist(), vr.tolist(),
        bin_index(vr, BIN_EDGES_M).tolist(), both[:n_f], [None if m is None else set(m.values()) for m in both[n_f:]],
    )
