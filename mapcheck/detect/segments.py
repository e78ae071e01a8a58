"""Sparse stop-line representation: probability mask -> line segments, and the paper's fragment merge.

The paper's "Sparse Representation": connected components of the thresholded segmentation mask (8-connected),
PCA of each component for its axis, start and end points from projecting the component's extreme points onto
that axis, then a pairwise refinement that merges fragments of one stop line when the mean perpendicular
distance of ``n`` interpolated points is below ``d_thresh`` (0.3 m) and the angle is below ``a_thresh`` (8 deg).
Angles are computed from orientations in [0, pi), never from slopes, so lines along either axis work.

Frames: ``"grid"`` segments are in continuous (row, col) cell coordinates (lengths in cells; GridSpec's
convention, cell centres at integer + 0.5); ``"ego"`` and ``"map"`` segments are in metres.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from mapcheck.errors import InputError
from mapcheck.geo import SE2
from mapcheck.grid.spec import GridSpec
from mapcheck.typing import AnyArray, FloatArray


def _point(v: object, name: str) -> FloatArray:
    a = np.array(v, dtype=np.float64).reshape(-1)
    if a.shape != (2,) or not np.all(np.isfinite(a)):
        raise InputError(f"segment {name} must be two finite numbers, got {v!r}")
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Segment:
    """A straight stop-line segment ``p_start -> p_end`` in ``frame`` with a detection score."""

    p_start: FloatArray
    p_end: FloatArray
    frame: str = "ego"
    score: float = 1.0
    n_pixels: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "p_start", _point(self.p_start, "p_start"))
        object.__setattr__(self, "p_end", _point(self.p_end, "p_end"))
        if not math.isfinite(self.score):
            raise InputError(f"segment score must be finite, got {self.score}")
        if self.n_pixels < 0:
            raise InputError(f"segment n_pixels must be >= 0, got {self.n_pixels}")

    def _key(self) -> tuple[object, ...]:
        return (*self.p_start.tolist(), *self.p_end.tolist(), self.frame, self.score, self.n_pixels)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Segment) and self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())

    def __repr__(self) -> str:
        (x0, y0), (x1, y1) = self.p_start.tolist(), self.p_end.tolist()
        return f"Segment(({x0:.3f}, {y0:.3f}) -> ({x1:.3f}, {y1:.3f}), frame={self.frame!r}, score={self.score:.3f})"

    @classmethod
    def from_polyline(cls, xy: FloatArray, frame: str = "map", score: float = 1.0) -> Segment:
        """The chord (first -> last vertex) of a (K, 2) polyline, e.g. a map stop line's ``xy_m``."""
        p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        if p.shape[0] < 2:
            raise InputError(f"a segment needs a polyline of at least two points, got {p.shape[0]}")
        return cls(p[0], p[-1], frame=frame, score=score)

    @property
    def length_m(self) -> float:
        """Euclidean start-end distance (metres; cells in the grid frame)."""
        return float(np.hypot(*(self.p_end - self.p_start)))

    @property
    def orientation_rad(self) -> float:
        """Undirected angle of the segment in [0, pi); 0 for a zero-length segment."""
        d = self.p_end - self.p_start
        a = math.atan2(float(d[1]), float(d[0])) % math.pi
        return 0.0 if a >= math.pi else a

    @property
    def midpoint(self) -> FloatArray:
        """(2,) centre of the segment."""
        return 0.5 * (self.p_start + self.p_end)

    @property
    def direction(self) -> FloatArray:
        """(2,) unit vector start -> end; (1, 0) for a zero-length segment."""
        d = self.p_end - self.p_start
        n = float(np.hypot(*d))
        return d / n if n > 0 else np.array([1.0, 0.0])

    def as_array(self) -> FloatArray:
        """(2, 2) rows p_start, p_end."""
        return np.stack([self.p_start, self.p_end])

    def transformed(self, transform: SE2 | Callable[[FloatArray], FloatArray], frame: str) -> Segment:
        """The segment with both endpoints mapped by ``transform`` ((N, 2) -> (N, 2) or an SE2 dst_T_src)."""
        fn = transform.apply if isinstance(transform, SE2) else transform
        p = np.asarray(fn(self.as_array()), dtype=np.float64).reshape(2, 2)
        return Segment(p[0], p[1], frame=frame, score=self.score, n_pixels=self.n_pixels)

    def canonical(self) -> Segment:
        """The same segment with endpoints ordered so the direction angle lies in [0, pi)."""
        d = self.p_end - self.p_start
        if d[1] < 0 or (d[1] == 0 and d[0] < 0):
            return Segment(self.p_end, self.p_start, self.frame, self.score, self.n_pixels)
        return self


def segments_to_array(segs: Sequence[Segment]) -> FloatArray:
    """(N, 2, 2) endpoints of ``segs``; (0, 2, 2) when empty."""
    if not segs:
        return np.zeros((0, 2, 2))
    return np.stack([s.as_array() for s in segs])


def orientations(arr: FloatArray) -> FloatArray:
    """(N,) undirected angles in [0, pi) of (N, 2, 2) segments."""
    d = arr[:, 1] - arr[:, 0]
    a = np.mod(np.arctan2(d[:, 1], d[:, 0]), np.pi)
    return np.where(a >= np.pi, 0.0, a)


def angle_between_deg(theta_a: FloatArray, theta_b: FloatArray) -> FloatArray:
    """Acute angle in degrees [0, 90] between undirected orientations (broadcasting); the paper's angle()."""
    d = np.abs(np.asarray(theta_a)[..., :, None] - np.asarray(theta_b)[..., None, :]) % np.pi
    return np.degrees(np.minimum(d, np.pi - d))


def segment_frames(arr: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Origins (N, 2), unit directions (N, 2) and lengths (N,) of (N, 2, 2) segments."""
    d = arr[:, 1] - arr[:, 0]
    length = np.hypot(d[:, 0], d[:, 1])
    safe = np.where(length > 0, length, 1.0)
    u = np.where((length > 0)[:, None], d / safe[:, None], np.array([1.0, 0.0]))
    return arr[:, 0], u, length


def mean_perp_distance(a: FloatArray, b: FloatArray, n_interp: int = 10) -> FloatArray:
    """(N, M) paper's dist(l_i, l_j): mean perpendicular distance of points of ``a`` to the lines of ``b``.

    ``n_interp`` points spread evenly over each segment of ``a`` (endpoints included) are measured against the
    infinite line through each segment of ``b``.

    Exact and vectorized: the signed distance is linear along a segment, so the mean of its absolute value
    is |d0 + d1| / 2 unless the segment crosses the line; only crossing pairs evaluate the n points.
    """
    if n_interp < 2:
        raise InputError(f"n_interp must be >= 2, got {n_interp}")
    o, u, _ = segment_frames(b)
    nrm = np.column_stack([-u[:, 1], u[:, 0]])  # (M, 2) left normal
    c = np.einsum("mk,mk->m", nrm, o)  # signed distance of p is p . n - c
    s0 = a[:, 0] @ nrm.T - c  # (N, M)
    s1 = a[:, 1] @ nrm.T - c
    out: FloatArray = 0.5 * np.abs(s0 + s1)
    cross = (s0 * s1) < 0
    if np.any(cross):
        t = np.linspace(0.0, 1.0, n_interp)
        d0, d1 = s0[cross], s1[cross]
        out[cross] = np.abs(d0[:, None] + t[None, :] * (d1 - d0)[:, None]).mean(axis=1)
    return out


def _principal_axes(rc: FloatArray, lab: AnyArray, n_lab: int) -> tuple[FloatArray, FloatArray, AnyArray]:
    """Per-label mean (K, 2), unit principal axis (K, 2) and pixel count (K,) of labelled points (vectorized)."""
    n = np.bincount(lab, minlength=n_lab).astype(np.float64)
    safe = np.maximum(n, 1.0)
    mr = np.bincount(lab, rc[:, 0], n_lab) / safe
    mc = np.bincount(lab, rc[:, 1], n_lab) / safe
    dr, dc = rc[:, 0] - mr[lab], rc[:, 1] - mc[lab]
    crr = np.bincount(lab, dr * dr, n_lab) / safe
    ccc = np.bincount(lab, dc * dc, n_lab) / safe
    crc = np.bincount(lab, dr * dc, n_lab) / safe
    theta = 0.5 * np.arctan2(2.0 * crc, crr - ccc)  # major-axis angle of the 2x2 covariance
    axis = np.column_stack([np.cos(theta), np.sin(theta)])
    return np.column_stack([mr, mc]), axis, n


Threshold = float | FloatArray  # one value, or one per cell (an (H, W) map, see ``threshold_map``)


def threshold_map(spec: GridSpec, range_m: Sequence[float], thresholds: Sequence[float]) -> FloatArray:
    """(H, W) per-cell threshold that depends on the cell's distance from the ego origin.

    ``thresholds[k]`` holds at range ``range_m[k]`` (e.g. the range bins' centres); linear in between and
    constant beyond the first and last, so a line crossing a bin edge is not cut by a step in the threshold.
    """
    r = np.asarray(range_m, dtype=np.float64)
    t = np.asarray(thresholds, dtype=np.float64)
    if r.ndim != 1 or r.shape != t.shape or r.size == 0 or np.any(np.diff(r) <= 0) or not np.all(np.isfinite(t)):
        raise InputError(
            f"range thresholds need increasing ranges and as many finite thresholds, got {list(r)} / {list(t)}"
        )
    xy = spec.cell_centers_ego()
    dist = np.hypot(xy[..., 0], xy[..., 1])
    return np.interp(dist, r, t)


def extract_segments_grid(
    prob_or_mask: AnyArray, threshold: Threshold = 0.5, min_pixels: int = 3, min_length_cells: float = 0.0
) -> list[Segment]:
    """Segments in the grid frame ((row, col), cells) from an (H, W) probability map or boolean mask.

    Cells with value >= ``threshold`` (a float, or an (H, W) per-cell map) or True are foreground;
    8-connected components with at least ``min_pixels`` cells each give one segment along their PCA major axis,
    from the smallest to the largest projection of the component's cell centres onto that axis; ``score`` is
    the mean value over the component.
    Components are returned in label order (raster order of their first cell): deterministic.
    """
    img = np.asarray(prob_or_mask)
    if img.ndim != 2:
        raise InputError(f"expected an (H, W) mask, got shape {img.shape}")
    values = img.astype(np.float64)
    fg = img if img.dtype == np.bool_ else values >= threshold
    n_lab, labels = cv2.connectedComponents(fg.astype(np.uint8), connectivity=8, ltype=cv2.CV_32S)
    if n_lab <= 1:
        return []
    rr, cc = np.nonzero(labels)
    lab = labels[rr, cc].astype(np.int64)
    rc = np.column_stack([rr, cc]).astype(np.float64) + 0.5
    mean, axis, count = _principal_axes(rc, lab, n_lab)
    t = np.einsum("ij,ij->i", rc - mean[lab], axis[lab])
    tmin = np.full(n_lab, np.inf)
    tmax = np.full(n_lab, -np.inf)
    np.minimum.at(tmin, lab, t)
    np.maximum.at(tmax, lab, t)
    score = np.bincount(lab, values[rr, cc], n_lab) / np.maximum(count, 1.0)
    out: list[Segment] = []
    for k in range(1, n_lab):
        if count[k] < min_pixels or tmax[k] - tmin[k] < min_length_cells:
            continue
        p0, p1 = mean[k] + tmin[k] * axis[k], mean[k] + tmax[k] * axis[k]
        out.append(Segment(p0, p1, frame="grid", score=float(score[k]), n_pixels=int(count[k])).canonical())
    return out


def extract_segments(
    prob_or_mask: AnyArray, spec: GridSpec, threshold: Threshold = 0.5, min_pixels: int = 3, min_length_m: float = 0.0
) -> list[Segment]:
    """Segments in the ego frame (metres) from an (H, W) probability map or mask on ``spec``'s grid."""
    if tuple(np.shape(prob_or_mask)) != spec.shape:
        raise InputError(f"mask of shape {np.shape(prob_or_mask)} does not fit the grid {spec.shape}")
    grid = extract_segments_grid(prob_or_mask, threshold, min_pixels, min_length_m / spec.resolution_m)
    return [s.transformed(spec.cell_to_ego, "ego").canonical() for s in grid]


def _combine(a: Segment, b: Segment) -> Segment:
    """One segment spanning both.

    Its axis runs through the length-weighted centre along the length-weighted (double-angle) mean
    orientation; its endpoints are the extreme projections of all four endpoints onto that axis.
    """
    wa, wb = a.length_m + 1e-9, b.length_m + 1e-9
    ang = 2.0 * np.array([a.orientation_rad, b.orientation_rad])
    w = np.array([wa, wb])
    theta = 0.5 * math.atan2(float(w @ np.sin(ang)), float(w @ np.cos(ang)))
    u = np.array([math.cos(theta), math.sin(theta)])
    centre = (wa * a.midpoint + wb * b.midpoint) / (wa + wb)
    t = (np.concatenate([a.as_array(), b.as_array()]) - centre) @ u
    pa, pb = max(a.n_pixels, 1), max(b.n_pixels, 1)
    score = (pa * a.score + pb * b.score) / (pa + pb)
    return Segment(
        centre + t.min() * u, centre + t.max() * u, a.frame, float(score), a.n_pixels + b.n_pixels
    ).canonical()


def _gap(a: FloatArray, b: FloatArray) -> FloatArray:
    """(N, M) gap along the axis of each ``b`` between it and the projection of each ``a`` (0 if they overlap)."""
    o, u, length = segment_frames(b)
    t0 = np.einsum("nk,mk->nm", a[:, 0], u) - np.einsum("mk,mk->m", o, u)
    t1 = np.einsum("nk,mk->nm", a[:, 1], u) - np.einsum("mk,mk->m", o, u)
    lo, hi = np.minimum(t0, t1), np.maximum(t0, t1)
    gap: FloatArray = np.maximum(0.0, np.maximum(lo - length[None, :], -hi))
    return gap


def _pair_cost(arr: FloatArray, rows: AnyArray, n_interp: int) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Symmetric distance, angle and gap between ``arr[rows]`` and all of ``arr``."""
    sub = arr[rows]
    dist = np.minimum(mean_perp_distance(sub, arr, n_interp), mean_perp_distance(arr, sub, n_interp).T)
    theta = orientations(arr)
    ang = angle_between_deg(theta[rows], theta)
    gap = np.minimum(_gap(sub, arr), _gap(arr, sub).T)
    return dist, ang, gap


def merge_segments(
    segs: Sequence[Segment],
    dist_thresh_m: float = 0.3,
    angle_thresh_deg: float = 8.0,
    n_interp: int = 10,
    max_gap_m: float = 3.0,
) -> list[Segment]:
    """The paper's pairwise refinement: merge fragments of one stop line until no pair qualifies.

    A pair (i, j) qualifies when angle(l_i, l_j) < ``angle_thresh_deg`` and dist(l_i, l_j) < ``dist_thresh_m``
    for either order (dist = mean perpendicular distance of ``n_interp`` points of one to the other's line) and
    their gap along the axis is at most ``max_gap_m``. The paper sets no gap limit (pass ``math.inf``), but
    without one, aligned noise blobs anywhere on a line's extension chain into lines tens of metres long;
    3 m bridges occlusion by a car or a worn stretch of paint. Each step merges the
    qualifying pair with the smallest distance (ties: lowest indices) into one segment spanning both, stored at
    the lower index; the result keeps input order and is deterministic. All segments must share one frame.
    """
    if len({s.frame for s in segs}) > 1:
        raise InputError("merge_segments needs segments in one frame", hint="transform them first")
    cur: list[Segment | None] = list(segs)
    k = len(cur)
    if k < 2:
        return [s for s in cur if s is not None]
    arr = segments_to_array(segs)
    dist, ang, gap = _pair_cost(arr, np.arange(k), n_interp)
    ok = (dist < dist_thresh_m) & (ang < angle_thresh_deg) & (gap <= max_gap_m)
    np.fill_diagonal(ok, False)
    alive = np.ones(k, dtype=bool)
    while True:
        cost = np.where(ok & alive[:, None] & alive[None, :], dist, np.inf)
        flat = int(np.argmin(cost))
        i, j = divmod(flat, k)
        if not math.isfinite(cost[i, j]):
            break
        i, j = min(i, j), max(i, j)
        a, b = cur[i], cur[j]
        assert a is not None and b is not None
        merged = _combine(a, b)
        cur[i], cur[j] = merged, None
        alive[j] = False
        arr[i] = merged.as_array()
        d_i, a_i, g_i = _pair_cost(arr, np.array([i]), n_interp)
        row = (d_i[0] < dist_thresh_m) & (a_i[0] < angle_thresh_deg) & (g_i[0] <= max_gap_m)
        row[i] = False
        ok[i, :], ok[:, i] = row, row
        dist[i, :], dist[:, i] = d_i[0], d_i[0]
    return [s for s in cur if s is not None]


def mask_to_segments(
    prob_or_mask: AnyArray,
    spec: GridSpec,
    threshold: Threshold = 0.5,
    min_pixels: int = 3,
    min_length_m: float = 1.0,
    merge_dist_m: float = 0.3,
    merge_angle_deg: float = 8.0,
    merge_max_gap_m: float = 3.0,
) -> list[Segment]:
    """The whole sparse step in the ego frame: extract, merge fragments, then drop lines under ``min_length_m``."""
    segs = extract_segments(prob_or_mask, spec, threshold, min_pixels, 0.0)
    merged = merge_segments(segs, merge_dist_m, merge_angle_deg, max_gap_m=merge_max_gap_m)
    return [s for s in merged if s.length_m >= min_length_m]
