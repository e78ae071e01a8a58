"""Algorithm 1 of the paper: greedy association of predicted stop lines with ground-truth lines.

For each ground-truth line, in input order, among the predictions still unmatched that *overlap* it and whose
angle to it is below ``a_thresh``, take the one at the smallest distance; count it, add its distance to
``e_total``, delete both. ``n_neg`` is the number of predictions left over (false alarms).

Definitions (docs/evaluation.md):
- overlap: project the prediction's two endpoints onto the ground-truth line's axis (t = 0 at its start,
  t = length at its end); the interval they span must intersect [-margin_m, length + margin_m].
- distance: the mean perpendicular distance of ``n_interp`` points spread evenly over the prediction
  (endpoints included) to the ground-truth line's infinite axis: the paper's dist(), the same measure as the
  fragment merge. ``distance_from="gt"`` reads dist(l_g, l_p) literally instead (ground-truth points to the
  prediction's line).
- angle: the acute angle between the two orientations, in degrees; strictly below ``angle_thresh_deg``.
- a candidate must also have distance <= ``max_dist_m`` (inf for the paper's evaluation).
Ties in distance go to the lowest prediction index, as in the paper's strict ``<`` scan.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from mapcheck.detect.segments import (
    Segment,
    angle_between_deg,
    mean_perp_distance,
    orientations,
    segment_frames,
    segments_to_array,
)
from mapcheck.errors import InputError
from mapcheck.typing import BoolArray, FloatArray

_CHUNK_PAIRS = 2_000_000  # pairs evaluated at once; bounds memory for large inputs


@dataclass(frozen=True)
class Match:
    """One associated pair; offsets are of the prediction's midpoint in the ground-truth line's frame.

    ``perp_offset_m`` is signed, positive to the left of the ground-truth direction (start -> end);
    ``along_offset_m`` is the prediction midpoint's position along the ground-truth axis minus the
    ground-truth midpoint's; ``overlap_m`` the length of the intersection of the projected intervals.
    """

    gt_index: int
    pred_index: int
    distance_m: float
    angle_deg: float
    perp_offset_m: float
    along_offset_m: float
    overlap_m: float


@dataclass(frozen=True)
class AssociationResult:
    """Algorithm 1's output (``n_pos``, ``n_neg``, ``e_total_m``) and the pairs behind it."""

    n_gt: int
    n_pred: int
    n_pos: int
    n_neg: int
    e_total_m: float
    matches: tuple[Match, ...]
    unmatched_gt: tuple[int, ...]
    unmatched_pred: tuple[int, ...]

    @property
    def mae_m(self) -> float | None:
        """Mean distance error of the matches, None without matches."""
        return self.e_total_m / self.n_pos if self.n_pos else None

    def match_of_gt(self) -> dict[int, Match]:
        """Matches keyed by ground-truth index."""
        return {m.gt_index: m for m in self.matches}


@dataclass(frozen=True)
class PairGeometry:
    """(N, M) pairwise quantities between ground truth (rows) and predictions (columns)."""

    distance_m: FloatArray
    angle_deg: FloatArray
    t_lo: FloatArray  # projected prediction interval on the ground-truth axis, start
    t_hi: FloatArray  # ... end
    gt_length: FloatArray  # (N,)

    def overlaps(self, margin_m: float = 0.0) -> BoolArray:
        """The overlap test of the module docstring."""
        return (self.t_hi >= -margin_m) & (self.t_lo <= self.gt_length[:, None] + margin_m)


def pair_geometry(
    gt: FloatArray, pred: FloatArray, n_interp: int = 10, distance_from: Literal["pred", "gt"] = "pred"
) -> PairGeometry:
    """Pairwise distance, angle and projected intervals of (N, 2, 2) ground truth and (M, 2, 2) predictions."""
    o, u, length = segment_frames(gt)
    base = np.einsum("nk,nk->n", o, u)[:, None]
    t0 = _dot(pred[:, 0], u) - base
    t1 = _dot(pred[:, 1], u) - base
    if distance_from == "pred":
        dist = mean_perp_distance(pred, gt, n_interp).T
    elif distance_from == "gt":
        dist = mean_perp_distance(gt, pred, n_interp)
    else:
        raise InputError(f"distance_from must be 'pred' or 'gt', got {distance_from!r}")
    ang = angle_between_deg(orientations(gt), orientations(pred))
    return PairGeometry(dist, ang, np.minimum(t0, t1), np.maximum(t0, t1), length)


def _dot(points: FloatArray, u: FloatArray) -> FloatArray:
    """(N, M) dot products of (M, 2) points with (N, 2) unit vectors."""
    return u @ points.T


def _as_array(segs: Sequence[Segment] | FloatArray, name: str) -> FloatArray:
    if isinstance(segs, np.ndarray):
        arr = np.asarray(segs, dtype=np.float64)
        if arr.ndim != 3 or arr.shape[1:] != (2, 2):
            raise InputError(f"{name} must be (N, 2, 2) endpoints, got shape {arr.shape}")
        return arr
    frames = {s.frame for s in segs}
    if len(frames) > 1:
        raise InputError(f"{name} segments are in several frames {sorted(frames)}", hint="transform them first")
    return segments_to_array(segs)


def associate(
    gt: Sequence[Segment] | FloatArray,
    pred: Sequence[Segment] | FloatArray,
    angle_thresh_deg: float = 8.0,
    margin_m: float = 0.0,
    max_dist_m: float = math.inf,
    n_interp: int = 10,
    distance_from: Literal["pred", "gt"] = "pred",
) -> AssociationResult:
    """Algorithm 1: greedy in ground-truth order, nearest overlapping and aligned prediction; see module doc.

    ``gt`` and ``pred`` are segments (one frame, the same for both) or (N, 2, 2) endpoint arrays.
    Pairwise geometry is vectorized in chunks of ground-truth rows; the greedy loop keeps the paper's order.
    """
    g, p = _as_array(gt, "gt"), _as_array(pred, "pred")
    if not isinstance(gt, np.ndarray) and not isinstance(pred, np.ndarray) and gt and pred:
        if gt[0].frame != pred[0].frame:
            raise InputError(f"gt is in frame {gt[0].frame!r} but pred in {pred[0].frame!r}", hint="transform one")
    n, m = len(g), len(p)
    free = np.ones(m, dtype=bool)
    matches: list[Match] = []
    unmatched_gt: list[int] = []
    e_total = 0.0
    rows = max(1, _CHUNK_PAIRS // max(m, 1))
    p_mid = 0.5 * (p[:, 0] + p[:, 1])
    for start in range(0, n, rows):
        chunk = g[start : start + rows]
        if m == 0:
            unmatched_gt.extend(range(start, start + len(chunk)))
            continue
        geo = pair_geometry(chunk, p, n_interp, distance_from)
        cand = geo.overlaps(margin_m) & (geo.angle_deg < angle_thresh_deg) & (geo.distance_m <= max_dist_m)
        cost = np.where(cand, geo.distance_m, np.inf)
        for r in range(len(chunk)):
            row = np.where(free, cost[r], np.inf)
            j = int(np.argmin(row))
            if not math.isfinite(row[j]):
                unmatched_gt.append(start + r)
                continue
            free[j] = False
            d = float(row[j])
            e_total += d
            matches.append(_match(chunk[r], start + r, j, p_mid[j], d, geo, r))
    unmatched_pred = tuple(int(j) for j in np.flatnonzero(free))
    return AssociationResult(
        n, m, len(matches), len(unmatched_pred), e_total, tuple(matches), tuple(unmatched_gt), unmatched_pred
    )


def _match(gt_seg: FloatArray, i: int, j: int, mid: FloatArray, d: float, geo: PairGeometry, r: int) -> Match:
    o, u, length = segment_frames(gt_seg[None])
    rel = mid - o[0]
    along = float(rel @ u[0]) - 0.5 * float(length[0])
    perp = float(rel @ np.array([-u[0, 1], u[0, 0]]))
    lo, hi = float(geo.t_lo[r, j]), float(geo.t_hi[r, j])
    overlap = max(0.0, min(hi, float(length[0])) - max(lo, 0.0))
    return Match(i, j, d, float(geo.angle_deg[r, j]), perp, along, overlap)
