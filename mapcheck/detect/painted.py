"""Painted lines: map stop lines that together are one line of paint, and detections that cover several.

Real maps draw one stop line per lane, touching end to end, or two lines about 1 m apart, where the street has
one painted line. Two lines (any frame, metres) belong to one *painted group* when their acute angle is at
most ``PAINT_ANGLE_DEG`` and they are

- **collinear**: mean perpendicular distance (the larger of both directions) <= ``COLLINEAR_OFFSET_M`` and
  the gap between them along the axis <= ``TOUCH_GAP_M`` (touching or overlapping), or
- **stacked**: mean perpendicular distance <= ``STACK_DIST_M`` and their projections overlap by at least
  ``STACK_OVERLAP`` of the shorter line's length.

Groups are the transitive closure, joined closest pair first; a join that would make a group wider than
``MAX_BAND_M`` across its axis is refused (two lone lines that relate always join), so chains of stacks do not
grow into a block. Deterministic.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mapcheck.detect.association import AssociationResult, Match
from mapcheck.detect.segments import angle_between_deg, mean_perp_distance, orientations, segment_frames
from mapcheck.typing import FloatArray, IntArray

PAINT_ANGLE_DEG = 10.0
COLLINEAR_OFFSET_M = 0.3
TOUCH_GAP_M = 0.5
STACK_DIST_M = 1.5
STACK_OVERLAP = 0.5
MAX_BAND_M = 1.8
MIN_COVER = 0.5  # a detection covers a map line when its projection spans this fraction of the line
_PREFILTER_M = STACK_DIST_M + TOUCH_GAP_M  # boxes farther apart than this cannot relate


@dataclass(frozen=True)
class PaintedGroups:
    """Painted groups of N lines.

    ``label`` (N,): the group of each line (0..G-1, numbered by smallest member); ``members`` per group;
    ``twins`` per line: the other lines of its group stacked on it (overlapping along its length).
    """

    label: IntArray
    members: tuple[tuple[int, ...], ...]
    twins: tuple[tuple[int, ...], ...]


@dataclass(frozen=True)
class PairRelation:
    """How two lines relate: angle (deg), lateral distance (m), gap along the axis (m), overlap fraction."""

    angle_deg: float
    lateral_m: float
    gap_m: float
    overlap: float

    @property
    def collinear(self) -> bool:
        """Touching or overlapping, on one axis."""
        return self.angle_deg <= PAINT_ANGLE_DEG and self.lateral_m <= COLLINEAR_OFFSET_M and self.gap_m <= TOUCH_GAP_M

    @property
    def stacked(self) -> bool:
        """Parallel near-duplicates overlapping along their length."""
        return self.angle_deg <= PAINT_ANGLE_DEG and self.lateral_m <= STACK_DIST_M and self.overlap >= STACK_OVERLAP

    @property
    def same_paint(self) -> bool:
        """Either relation: one painted line."""
        return self.collinear or self.stacked


def _interval(a: FloatArray, b: FloatArray) -> tuple[float, float, float]:
    """(lo, hi, length of a): b's endpoints projected onto a's axis (t = 0 at a's start)."""
    o, u, length = segment_frames(a[None])
    t = (b - o[0]) @ u[0]
    return float(t.min()), float(t.max()), float(length[0])


def _pair_terms(a: FloatArray, b: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Elementwise over (P, 2, 2) pairs: (mean |offset| of b's points from a's axis, gap, overlap, a's length).

    The offset is the mean over ``n = 10`` points spread over b (the association's distance); gap and overlap
    are those of b's projection onto a's span.
    """
    o, u, length = segment_frames(a)
    nrm = np.column_stack([-u[:, 1], u[:, 0]])
    rel = b - o[:, None, :]  # (P, 2, 2)
    s = np.einsum("pek,pk->pe", rel, nrm)
    t = np.einsum("pek,pk->pe", rel, u)
    w = np.linspace(0.0, 1.0, 10)
    off = np.abs(s[:, :1] + w[None, :] * (s[:, 1:] - s[:, :1])).mean(axis=1)
    lo, hi = t.min(axis=1), t.max(axis=1)
    gap = np.maximum(0.0, np.maximum(lo - length, -hi))
    overlap = np.maximum(0.0, np.minimum(hi, length) - np.maximum(lo, 0.0))
    return off, gap, overlap, length


def _relations(a: FloatArray, b: FloatArray) -> list[PairRelation]:
    """``relation`` of each pair of (P, 2, 2) lines ``a`` and ``b``, vectorized."""
    if len(a) == 0:
        return []
    ang = angle_between_deg(orientations(a)[:, None], orientations(b)[:, None])[:, 0, 0]
    off_ab, gap_ab, ov_ab, len_a = _pair_terms(a, b)
    off_ba, gap_ba, ov_ba, len_b = _pair_terms(b, a)
    shorter = np.minimum(len_a, len_b)
    frac = np.where(shorter > 0, np.minimum(ov_ab, ov_ba) / np.where(shorter > 0, shorter, 1.0), 0.0)
    cols = (ang, np.maximum(off_ab, off_ba), np.minimum(gap_ab, gap_ba), frac)
    return [PairRelation(*(float(c[k]) for c in cols)) for k in range(len(a))]


def relation(a: FloatArray, b: FloatArray) -> PairRelation:
    """The relation of two (2, 2) lines (see the module docstring)."""
    return _relations(a[None], b[None])[0]


def _candidate_pairs(segs: FloatArray) -> list[tuple[int, int]]:
    """Pairs i < j whose bounding boxes come within ``_PREFILTER_M`` (a sweep along x)."""
    lo, hi = segs.min(axis=1), segs.max(axis=1)
    order = np.argsort(lo[:, 0], kind="stable")
    lo_x = lo[order, 0]
    ends = np.searchsorted(lo_x, hi[order, 0] + _PREFILTER_M, side="right")
    out: list[tuple[int, int]] = []
    for k, i in enumerate(order.tolist()):
        js = order[k + 1 : int(ends[k])]
        js = js[(lo[js, 1] <= hi[i, 1] + _PREFILTER_M) & (hi[js, 1] >= lo[i, 1] - _PREFILTER_M)]
        out.extend((min(i, j), max(i, j)) for j in js.tolist())
    return sorted(out)


def group_line(segs: FloatArray, members: Sequence[int]) -> FloatArray:
    """(2, 2) the union's centre line of lines ``members`` of ``segs``.

    It passes through the length-weighted centre of the members' midpoints along their length-weighted
    (double-angle) mean orientation, spans all their end points and runs the way the first member runs.
    """
    sub = segs[list(members)]
    _, u, length = segment_frames(sub)
    w = length + 1e-9
    ang = 2.0 * orientations(sub)
    theta = 0.5 * math.atan2(float(w @ np.sin(ang)), float(w @ np.cos(ang)))
    axis = np.array([math.cos(theta), math.sin(theta)])
    if float(axis @ u[0]) < 0:
        axis = -axis
    centre = (w[:, None] * sub.mean(axis=1)).sum(axis=0) / w.sum()
    t = (sub.reshape(-1, 2) - centre) @ axis
    return np.stack([centre + t.min() * axis, centre + t.max() * axis])


def _band_m(segs: FloatArray, members: Sequence[int]) -> float:
    """Width across the union's axis of all the members' end points."""
    line = group_line(segs, members)
    d = line[1] - line[0]
    n = np.array([-d[1], d[0]]) / max(float(np.hypot(*d)), 1e-9)
    t = (segs[list(members)].reshape(-1, 2) - line[0]) @ n
    return float(t.max() - t.min())


def painted_groups(segs: FloatArray) -> PaintedGroups:
    """Group (N, 2, 2) lines into painted lines; every line is in exactly one group (maybe alone)."""
    n = len(segs)
    pairs = _candidate_pairs(segs)
    idx = np.array(pairs, dtype=np.int64).reshape(-1, 2)
    rels = dict(zip(pairs, _relations(segs[idx[:, 0]], segs[idx[:, 1]]), strict=True))
    joined = sorted((r.lateral_m, i, j) for (i, j), r in rels.items() if r.same_paint)
    root = list(range(n))
    sets: dict[int, list[int]] = {i: [i] for i in range(n)}

    def find(i: int) -> int:
        while root[i] != i:
            root[i] = root[root[i]]
            i = root[i]
        return i

    for _, i, j in joined:
        a, b = find(i), find(j)
        if a == b or (len(sets[a]) + len(sets[b]) > 2 and _band_m(segs, sets[a] + sets[b]) > MAX_BAND_M):
            continue
        a, b = min(a, b), max(a, b)
        root[b] = a
        sets[a] = sorted(sets[a] + sets.pop(b))
    members = tuple(tuple(sets[r]) for r in sorted(sets))
    label = np.zeros(n, dtype=np.int64)
    for g, mem in enumerate(members):
        label[list(mem)] = g
    twins: list[list[int]] = [[] for _ in range(n)]
    for (i, j), r in rels.items():
        if label[i] == label[j] and r.overlap >= STACK_OVERLAP and r.lateral_m > COLLINEAR_OFFSET_M:
            twins[i].append(j)
            twins[j].append(i)
    return PaintedGroups(label, members, tuple(tuple(sorted(t)) for t in twins))


def line_offsets(ref: FloatArray, seg: FloatArray) -> tuple[float, float, float]:
    """(perp, along, overlap) of the (2, 2) ``seg`` against the (2, 2) ``ref`` line, as in ``Match``.

    ``perp``: its midpoint's signed offset (left of ref's start -> end positive); ``along``: its midpoint's
    position along ref minus ref's midpoint's; ``overlap``: the length of its projection's overlap with ref.
    """
    o, u, length = segment_frames(ref[None])
    rel = seg.mean(axis=0) - o[0]
    perp = float(rel @ np.array([-u[0, 1], u[0, 0]]))
    lo, hi, ln = _interval(ref, seg)
    return perp, float(rel @ u[0]) - 0.5 * float(length[0]), max(0.0, min(hi, ln) - max(lo, 0.0))


def clip_to_span(ref: FloatArray, seg: FloatArray) -> FloatArray | None:
    """The part of the (2, 2) ``seg`` whose projection onto ``ref`` lies within ref's span; None if none."""
    _, u, length = segment_frames(ref[None])
    t0, t1 = (seg - ref[0]) @ u[0]
    if abs(t1 - t0) < 1e-9:
        return None
    s = sorted(((0.0 - t0) / (t1 - t0), (float(length[0]) - t0) / (t1 - t0)))
    a, b = max(0.0, s[0]), min(1.0, s[1])
    if b <= a:
        return None
    d = seg[1] - seg[0]
    return np.stack([seg[0] + a * d, seg[0] + b * d])


@dataclass(frozen=True)
class SharedMatch:
    """A map line covered by a detection that Algorithm 1 gave to ``via_index``, a line of its group."""

    match: Match
    piece: FloatArray  # (2, 2) the part of the detection over this line's span
    via_index: int


def cover(
    gt: FloatArray, det: FloatArray, angle_thresh_deg: float, max_dist_m: float, min_cover: float = MIN_COVER
) -> tuple[float, float, FloatArray] | None:
    """(distance, angle, piece) when the (2, 2) ``det`` covers the (2, 2) ``gt`` line, else None.

    Covering: its projection spans >= ``min_cover`` of the line's length, its angle is below
    ``angle_thresh_deg`` and the mean perpendicular distance of the piece over the line's span is <= ``max_dist_m``.
    """
    lo, hi, length = _interval(gt, det)
    if length <= 0 or min(hi, length) - max(lo, 0.0) < min_cover * length:
        return None
    ang = float(angle_between_deg(orientations(gt[None]), orientations(det[None]))[0, 0])
    piece = clip_to_span(gt, det)
    if ang >= angle_thresh_deg or piece is None:
        return None
    dist = float(mean_perp_distance(piece[None], gt[None])[0, 0])
    return (dist, ang, piece) if dist <= max_dist_m else None


def shared_matches(
    gt: FloatArray,
    det: FloatArray,
    result: AssociationResult,
    label: IntArray,
    angle_thresh_deg: float,
    max_dist_m: float,
    min_cover: float = MIN_COVER,
) -> dict[int, SharedMatch]:
    """After Algorithm 1: the ground-truth lines it left unmatched that a detection of their painted group covers.

    Keyed by ground-truth index; the detection must have been matched to a line of the same group (``label``,
    (N,)) and cover this one (``cover``); the nearest such detection wins (ties: lowest detection index).
    """
    pairs = [(m.gt_index, m.pred_index) for m in result.matches]
    return shared_of_pairs(gt, det, pairs, result.unmatched_gt, label, angle_thresh_deg, max_dist_m, min_cover)


def shared_of_pairs(
    gt: FloatArray,
    det: FloatArray,
    pairs: Sequence[tuple[int, int]],
    unmatched_gt: Sequence[int],
    label: IntArray,
    angle_thresh_deg: float,
    max_dist_m: float,
    min_cover: float = MIN_COVER,
) -> dict[int, SharedMatch]:
    """``shared_matches`` from Algorithm 1's (gt, pred) ``pairs`` (in ground-truth order) and ``unmatched_gt``."""
    by_group: dict[int, list[tuple[int, int]]] = {}
    for g, j in pairs:
        by_group.setdefault(int(label[g]), []).append((g, j))
    out: dict[int, SharedMatch] = {}
    for k in unmatched_gt:
        best: tuple[float, int, SharedMatch] | None = None
        for g, j in by_group.get(int(label[k]), []):
            c = cover(gt[k], det[j], angle_thresh_deg, max_dist_m, min_cover)
            if c is None or (best is not None and (c[0], j) >= best[:2]):
                continue
            perp, along, overlap = line_offsets(gt[k], c[2])
            mt = Match(k, j, c[0], c[1], perp, along, overlap)
            best = (c[0], j, SharedMatch(mt, c[2], g))
        if best is not None:
            out[k] = best[2]
    return out
