"""Line geometry of the decisions: carrying a map line onto observed paint, and how two lines relate."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from mapcheck.changes.evidence import Observation, signed_angle_deg
from mapcheck.typing import FloatArray


def shifted_line(
    xy: FloatArray, perp_m: float, angle_deg: float, centre_hint: FloatArray | None = None
) -> tuple[FloatArray, tuple[float, float]]:
    """The map line carried onto the observed line.

    ``perp_m`` is where the observed line crosses the map line's centre normal (left positive), ``angle_deg``
    its rotation. The map line is rotated about its midpoint and placed on the observed line with its midpoint
    at ``centre_hint`` projected onto that line (where whole-line detections put the paint's middle), else at
    the observed line's point nearest the old midpoint. Returns the new polyline and the midpoint's offset.
    """
    d = xy[-1] - xy[0]
    u = d / max(float(np.hypot(*d)), 1e-9)
    n = np.array([-u[1], u[0]])
    mid = 0.5 * (xy[0] + xy[-1])
    a = math.radians(angle_deg)
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    u_obs = rot @ u
    crossing = mid + perp_m * n
    ref = mid if centre_hint is None else np.asarray(centre_hint, dtype=np.float64)
    centre = crossing + float((ref - crossing) @ u_obs) * u_obs
    off = centre - mid
    out = (xy - mid) @ rot.T + centre
    return out, (float(off[0]), float(off[1]))


def perp_at_centre(o: Observation) -> float:
    """The detection's perpendicular offset where it crosses the map line's centre normal.

    A rotated line seen only in part has its midpoint off-centre; its offset at the centre is
    ``perp - tan(angle) * along``, which does not depend on which part was seen.
    """
    if not o.matched:
        return math.nan
    a = math.radians(o.angle_deg)
    if abs(a) > math.radians(20.0):
        return o.perp_offset_m
    return o.perp_offset_m - math.tan(a) * o.along_offset_m


NEAR_FIT_M = 15.0  # moved lines are fitted to the detections within this range of the ego ...
NEAR_FIT_MIN = 5  # ... or to the nearest this many


def fit_observed(map_xy: FloatArray, obs: Sequence[Observation]) -> tuple[float, float, FloatArray | None]:
    """(perp_m, angle_deg, centre) of the line through the detections' endpoints (total least squares).

    Each frame sees the paint from elsewhere and often only in part, but every detection lies on it: one fit over
    the nearest ones (within NEAR_FIT_M, at least NEAR_FIT_MIN) fixes its orientation better than the median of
    per-frame angles. ``perp_m`` is where the fitted line crosses the map line's centre normal (left
    positive); ``angle_deg`` its angle to the map line.
    ``centre`` is the median midpoint of those near detections that cover at least 80 % of the map line's
    length (whole views of the paint; None when there are none). Falls back to the medians with fewer than two
    detections.
    """
    medians = (float(np.median([perp_at_centre(o) for o in obs])), float(np.median([o.angle_deg for o in obs])))
    # Detections far away come out rotated (up to several degrees at 30-50 m): fit the nearest ones.
    ranges = np.sort([o.range_m for o in obs])
    reach = max(NEAR_FIT_M, float(ranges[min(len(ranges), NEAR_FIT_MIN) - 1])) if len(ranges) else 0.0
    dets = [o.detection for o in obs if o.detection is not None and o.range_m <= reach]
    if len(dets) < 2:
        return (*medians, None)
    length = float(np.hypot(*(map_xy[-1] - map_xy[0])))
    whole = [dd.mean(axis=0) for dd in dets if float(np.hypot(*(dd[1] - dd[0]))) >= 0.8 * length]
    hint = np.median(np.array(whole), axis=0) if whole else None
    pts = np.concatenate(dets).reshape(-1, 2)
    c = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - c, full_matrices=False)
    v = vt[0]
    ref = map_xy[[0, -1]]
    u = (ref[1] - ref[0]) / max(float(np.hypot(*(ref[1] - ref[0]))), 1e-9)
    if float(v @ u) < 0:
        v = -v
    ang = math.degrees(math.atan2(float(u[0] * v[1] - u[1] * v[0]), float(u @ v)))
    if abs(ang) > 20.0:  # a fit that disagrees this much with the matches is not trusted
        return (*medians, hint)
    n = np.array([-u[1], u[0]])
    mid = ref.mean(axis=0)
    # the fitted line c + s v meets the centre normal mid + t n: solve for t
    a = np.column_stack([n, -v])
    t = float(np.linalg.solve(a, c - mid)[0])
    return t, ang, hint


def same_paint(a: FloatArray, b: FloatArray, perp_m: float, angle_deg: float) -> bool:
    """True when line ``b`` lies along line ``a`` (two detections of one painted line).

    Along means: its midpoint within ``perp_m`` of a's axis, parallel within ``angle_deg``, and overlapping a
    along the axis (0.5 m of slack).
    """
    a2, b2 = a[[0, -1]], b[[0, -1]]
    length = float(np.hypot(*(a2[1] - a2[0])))
    if length < 1e-6:
        return False
    if max(point_segment_m(q, a2) for q in b2) <= 0.6:
        return True  # a piece lying on the line (a short piece's orientation is too noisy to compare)
    if abs(signed_angle_deg(a2, b2)) > angle_deg:
        return False
    u = (a2[1] - a2[0]) / length
    n = np.array([-u[1], u[0]])
    if abs(float((b2.mean(axis=0) - a2[0]) @ n)) > perp_m:
        return False
    t = (b2 - a2[0]) @ u
    return bool(t.max() >= -0.5 and t.min() <= length + 0.5)


def rotated_on(a: FloatArray, b: FloatArray, perp_m: float, angle_deg: float) -> bool:
    """True when line ``b`` is centred on line ``a`` (midpoint within ``perp_m`` of it) at up to ``angle_deg``.

    Two stop lines do not cross each other: such a cluster is ``a``'s paint whose detections came out rotated
    (far views, partial views of a skewed line), not a new line.
    """
    a2, b2 = a[[0, -1]], b[[0, -1]]
    if float(np.hypot(*(a2[1] - a2[0]))) < 1e-6:
        return False
    return point_segment_m(b2.mean(axis=0), a2) <= perp_m and abs(signed_angle_deg(a2, b2)) <= angle_deg


def point_segment_m(q: FloatArray, seg: FloatArray) -> float:
    """Distance (m) from point ``q`` to the (2, 2) segment ``seg``."""
    d = seg[1] - seg[0]
    t = float(np.clip((q - seg[0]) @ d / max(float(d @ d), 1e-12), 0.0, 1.0))
    return float(np.hypot(*(q - seg[0] - t * d)))


def meets_across(a: FloatArray, b: FloatArray, reach_m: float = 1.5) -> bool:
    """True when ``b`` runs across line ``a`` (over 45 degrees) and comes within ``reach_m`` of it.

    That is a lane marking meeting a stop line, not a stop line of its own (a crossing approach's line is metres
    away).
    """
    a2, b2 = a[[0, -1]], b[[0, -1]]
    if abs(signed_angle_deg(a2, b2)) <= 45.0:
        return False
    near = min(min(point_segment_m(q, a2) for q in b2), min(point_segment_m(q, b2) for q in a2))
    return near <= reach_m
