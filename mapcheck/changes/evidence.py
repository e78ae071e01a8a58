"""Evidence accumulation: each frame's detections (map frame) against the map's stop lines.

Per frame, every map stop line inside the reliable field of view (all of it inside the grid and its closest
point within ``max_range_m`` of the ego) is an *observation* in its range bin. Detections are associated to
the observed lines with Algorithm 1 (``mapcheck.detect.association``) with a search margin wide enough to catch moved
lines; a match records the signed perpendicular and along-line offsets and the signed angle. A detection matched to
one line of a painted line (``mapcheck.detect.painted``: per-lane lines touching end to end, stacked
near-duplicates) also counts for every other line of it that it covers (>= half its length, within the search
margin); stacked twins are measured against whichever twin lies nearest the detection. Detections
left unmatched are kept as candidates for new lines. From the ego's trace (every sweep) it records where the
ego drove over a map line in the line's direction and its lowest speed over the ``APPROACH_M`` before it.
Memory grows with observations, not with log length
of sweeps: one record per inference frame. Frames are integrated in batches (``mapcheck.changes.batch``: the
lines in view and Algorithm 1's matches of many frames at once), with exactly the evidence of frame by frame.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mapcheck.changes.batch import FrameBatch, LineMeasure, LineTable, frame_batch
from mapcheck.detect.association import associate
from mapcheck.detect.bins import BIN_EDGES_M, segment_range_m
from mapcheck.detect.painted import SharedMatch, painted_groups, shared_of_pairs
from mapcheck.detect.segments import Segment, mean_perp_distance
from mapcheck.geo import SE2
from mapcheck.grid.spec import GridSpec
from mapcheck.hdmap.model import HDMap
from mapcheck.typing import FloatArray


@dataclass(frozen=True)
class DetectionRates:
    """The model's measured recall and precision per range bin (from ``mapcheck evaluate``).

    The decision model: a present line in bin b is detected in a frame with probability ``recall[b]``, or
    ``recall[b] * faint_recall_factor`` when its paint is worn (``faint_fraction`` of lines); an absent one is
    "detected" (a false alarm near it) with probability ``false_rate[b]`` = clip((1 - precision[b]) * 0.25,
    0.01, 0.5).
    """

    recall: tuple[float, ...] = (0.8, 0.75, 0.7, 0.6, 0.5)
    precision: tuple[float, ...] = (0.9, 0.85, 0.8, 0.75, 0.65)
    source: str = "defaults"
    faint_fraction: float = 0.25  # share of stop lines with worn paint
    faint_recall_factor: float = 0.2  # worn paint is detected at this fraction of the bin's recall

    def __post_init__(self) -> None:
        if len(self.recall) != len(BIN_EDGES_M) - 1 or len(self.precision) != len(BIN_EDGES_M) - 1:
            raise ValueError("recall and precision need one value per range bin")

    @property
    def false_rate(self) -> tuple[float, ...]:
        """Per-bin probability of a false detection near an absent line."""
        return tuple(min(0.5, max(0.01, (1.0 - p) * 0.25)) for p in self.precision)

    @classmethod
    def from_metrics(cls, metrics: dict[str, Any] | None) -> DetectionRates:
        """From an evaluate JSON (``{"bins": [{"recall":..,"precision":..}, ...]}``); defaults where missing."""
        if not metrics or "bins" not in metrics:
            return cls()
        d = cls()
        rec, prec = list(d.recall), list(d.precision)
        for k, b in enumerate(metrics["bins"][: len(rec)]):
            if b.get("recall") is not None:
                rec[k] = float(min(0.99, max(0.05, b["recall"])))
            if b.get("precision") is not None:
                prec[k] = float(min(0.99, max(0.05, b["precision"])))
        return cls(tuple(rec), tuple(prec), "checkpoint")


@dataclass(frozen=True, slots=True)
class FrameDetections:
    """One inference frame: the ego pose and the detected segments in the map frame."""

    log: str
    stamp_ns: int
    map_T_ego: SE2
    detections: tuple[Segment, ...]
    stopped_xyh: tuple[tuple[float, float, float], ...] = ()  # stationary vehicles (x_m, y_m, yaw_rad), ego incl.
    moving_xyv: tuple[tuple[float, float, float, float, float], ...] = ()  # moving vehicles (id, x, y, vx, vy)


@dataclass(slots=True)
class Observation:
    """A map line inside the reliable field of view in one frame, and what was detected on it."""

    log: str
    stamp_ns: int
    bin: int
    range_m: float
    matched: bool = False
    perp_offset_m: float = math.nan
    along_offset_m: float = math.nan
    angle_deg: float = math.nan  # signed, detection minus map line, in (-90, 90]
    detection: FloatArray | None = None  # (2, 2) map frame
    traffic_stop: bool = False  # a stationary vehicle waited just upstream of the line, facing it
    via_line_id: int | None = None  # the detection was matched to this line of the same painted line


@dataclass(slots=True)
class Candidate:
    """An unmatched detection (map frame), kept for new-line clustering."""

    log: str
    stamp_ns: int
    segment: FloatArray  # (2, 2)
    score: float


@dataclass(frozen=True, slots=True)
class Crossing:
    """The ego drove over a map stop line in its direction; ``min_speed_mps`` over the approach before it."""

    log: str
    stamp_ns: int
    min_speed_mps: float


APPROACH_M = 15.0  # the stretch before a line over which a stop would show
MAX_PAIR_S = 1.5  # two sightings of a moving vehicle this close in time bracket a crossing
BATCH_FRAMES = 256  # frames integrated at once (changes/batch.py); bounds the batch's arrays


def _line_axes(seg: FloatArray) -> tuple[FloatArray, FloatArray, float]:
    """(midpoint, unit direction, half span + 0.5 m of slack) of a (2, 2) line."""
    length = float(np.hypot(*(seg[1] - seg[0])))
    return seg.mean(axis=0), (seg[1] - seg[0]) / max(length, 1e-9), 0.5 * length + 0.5


def line_crossings(trace: FloatArray, seg: FloatArray, heading_rad: float) -> list[tuple[float, float]]:
    """(t_s, min speed over the APPROACH_M before) for each time ``trace`` (N, 3: t_s, x_m, y_m) crosses ``seg``.

    Only crossings along ``heading_rad`` (within 45 degrees) and within the line's span count; a step longer
    than 5 m (a pose jump) is no crossing.
    """
    if trace.shape[0] < 2 or not math.isfinite(heading_rad):
        return []
    h = np.array([math.cos(heading_rad), math.sin(heading_rad)])
    mid, u, half = _line_axes(seg)
    rel = trace[:, 1:3] - mid
    ahead, side = rel @ h, rel @ u
    step = np.diff(trace[:, 1:3], axis=0)
    step_m = np.hypot(step[:, 0], step[:, 1])
    dt = np.maximum(np.diff(trace[:, 0]), 1e-3)
    speed = step_m / dt
    idx = np.flatnonzero((ahead[:-1] < 0) & (ahead[1:] >= 0) & (np.abs(side[1:]) <= half) & (step_m < 5.0))
    out = []
    for i in idx.tolist():
        if float(step[i] @ h) < 0.7 * float(step_m[i]):
            continue
        j = i
        while j > 0 and ahead[j - 1] >= -APPROACH_M and ahead[j - 1] < ahead[j] + 0.5 and step_m[j - 1] < 5.0:
            j -= 1
        out.append((float(trace[i + 1, 0]), float(speed[j : i + 1].min())))
    return out


def vehicle_waiting(
    seg: FloatArray, heading_rad: float | None, stopped: Sequence[tuple[float, float, float]]
) -> bool:
    """A stationary vehicle (x_m, y_m, yaw_rad) 0.5-10 m before the (2, 2) line, within its span, facing it.

    ``heading_rad`` is the driving direction across the line; None accepts either direction (a candidate new
    line, whose direction is not known).
    """
    if not stopped:
        return False
    mid, u, half = _line_axes(seg)
    dirs = [heading_rad] if heading_rad is not None else [math.atan2(u[0], -u[1]), math.atan2(-u[0], u[1])]
    for x, y, yaw in stopped:
        rel = np.array([x, y]) - mid
        if abs(float(rel @ u)) > half:
            continue
        for hd in dirs:
            ahead = float(rel @ np.array([math.cos(hd), math.sin(hd)]))
            if -10.0 <= ahead <= -0.5 and math.cos(yaw - hd) > 0.87:
                return True
    return False


@dataclass
class EvidenceAccumulator:
    """Accumulates observations per map stop line and unmatched detections across frames and logs."""

    hdmap: HDMap
    spec: GridSpec
    max_range_m: float = 50.0
    search_margin_m: float = 6.0
    angle_thresh_deg: float = 15.0
    observations: dict[int, list[Observation]] = field(default_factory=dict)
    candidates: list[Candidate] = field(default_factory=list)
    poses: list[tuple[str, int, SE2]] = field(default_factory=list)
    crossings: dict[int, list[Crossing]] = field(default_factory=dict)
    stopped: dict[tuple[str, int], tuple[tuple[float, float, float], ...]] = field(default_factory=dict)
    vehicle_crossings: dict[int, list[Crossing]] = field(default_factory=dict)
    _last_moving: dict[tuple[str, float], tuple[int, float, float]] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        self._ids = sorted(self.hdmap.stop_lines)
        self._index = {sid: k for k, sid in enumerate(self._ids)}
        self._map_segs = np.array(
            [Segment.from_polyline(self.hdmap.stop_lines[i].xy_m).as_array() for i in self._ids]
        ).reshape(-1, 2, 2)
        self.painted = painted_groups(self._map_segs)  # per-lane and stacked lines that are one painted line
        self._lines = LineTable.of(self._map_segs)
        self._measures = [LineMeasure.of(seg) for seg in self._map_segs]
        self._grouped = [len(self.painted.members[g]) > 1 for g in self.painted.label.tolist()]
        self._seg_min, self._seg_max = self._map_segs.min(axis=1), self._map_segs.max(axis=1)
        for i in self._ids:
            self.observations.setdefault(i, [])
            self.crossings.setdefault(i, [])
            self.vehicle_crossings.setdefault(i, [])

    def twin_ids(self, sid: int) -> tuple[int, ...]:
        """Map lines stacked on line ``sid`` as one painted line (drawn twice, about 1 m apart)."""
        return tuple(self._ids[t] for t in self.painted.twins[self._index[sid]])

    def in_view(self, segs_map: FloatArray, map_T_ego: SE2) -> tuple[np.ndarray, FloatArray]:
        """(N,) mask of (N, 2, 2) map-frame segments inside the reliable field of view, and their ranges."""
        if len(segs_map) == 0:
            return np.zeros(0, dtype=bool), np.zeros(0)
        ego = map_T_ego.inverse().apply(segs_map.reshape(-1, 2)).reshape(-1, 2, 2)
        inside = self.spec.contains(ego.reshape(-1, 2)).reshape(-1, 2).all(axis=1)
        rng = segment_range_m(ego)
        return inside & (rng < self.max_range_m), rng

    def add_frame(self, frame: FrameDetections) -> None:
        """Integrate one frame."""
        self.add_frames([frame])

    def add_frames(self, frames: Sequence[FrameDetections]) -> None:
        """Integrate many frames in order; in batches of BATCH_FRAMES, the same evidence as frame by frame."""
        for start in range(0, len(frames), BATCH_FRAMES):
            self._add_batch(frames[start : start + BATCH_FRAMES])

    def _add_batch(self, frames: Sequence[FrameDetections]) -> None:
        for f in frames:
            self.poses.append((f.log, f.stamp_ns, f.map_T_ego))
            if f.stopped_xyh:
                self.stopped[(f.log, f.stamp_ns)] = f.stopped_xyh
            if f.moving_xyv:
                self._vehicle_crossings(f)
        b = frame_batch(self._lines, [f.map_T_ego for f in frames], [f.detections for f in frames], self.spec,
                        self.max_range_m, self.angle_thresh_deg, self.search_margin_m)
        for k, f in enumerate(frames):
            self._integrate(f, b, k)

    def _integrate(self, frame: FrameDetections, b: FrameBatch, k: int) -> None:
        """Frame ``k`` of batch ``b``: an observation per line in view, a candidate per unexplained detection."""
        v0, v1, d0, d1 = b.vis_start[k], b.vis_start[k + 1], b.det_start[k], b.det_start[k + 1]
        vis = b.vis_line[v0:v1]
        det = b.det[d0:d1]
        matched = b.matches[k]
        if matched is None:  # rounding could decide: Algorithm 1 itself
            result = associate(self._map_segs[vis], det.copy(), angle_thresh_deg=self.angle_thresh_deg, margin_m=1.0,
                               max_dist_m=self.search_margin_m)
            matched = {vis[m.gt_index]: d0 + m.pred_index for m in result.matches}
        shared = self._shared(vis, det, matched, d0)
        for pos, gi in enumerate(vis):
            obs = Observation(frame.log, frame.stamp_ns, b.vis_bin[v0 + pos], b.vis_range_m[v0 + pos])
            j = matched.get(gi)
            if j is not None:
                self._record(obs, gi, b.det[j])
            elif pos in shared:
                self._record(obs, gi, shared[pos].piece)
                obs.via_line_id = self._ids[vis[shared[pos].via_index]]
            if frame.stopped_xyh:
                obs.traffic_stop = self._traffic_stops(gi, frame.stopped_xyh)
            self.observations[self._ids[gi]].append(obs)
        taken = set(matched.values())
        free = [j for j in range(d0, d1) if j not in taken]
        if free and len(vis) < len(self._ids):
            # Detections near a line seen only partly (outside the reliable view) are neither matches nor new.
            near = b.near_hidden[k]
            if near is None:
                hidden = np.setdiff1d(np.arange(len(self._ids)), vis)
                partial = associate(self._map_segs[hidden], det.copy(), angle_thresh_deg=self.angle_thresh_deg,
                                    margin_m=1.0, max_dist_m=1.0)
                near = {d0 + m.pred_index for m in partial.matches}
            free = [j for j in free if j not in near]
        for j in free:
            score = float(frame.detections[j - d0].score)
            self.candidates.append(Candidate(frame.log, frame.stamp_ns, b.det[j].copy(), score))

    def _shared(self, vis: list[int], det: FloatArray, matched: dict[int, int], d0: int) -> dict[int, SharedMatch]:
        """Lines in view left unmatched that a detection matched to a line of their painted line covers."""
        if not matched or len(matched) == len(vis):
            return {}
        unmatched = [pos for pos, gi in enumerate(vis) if gi not in matched]
        if not any(self._grouped[vis[pos]] for pos in unmatched):
            return {}
        labels = self.painted.label[vis]
        pairs = [(pos, matched[gi] - d0) for pos, gi in enumerate(vis) if gi in matched]
        if not {int(labels[p]) for p in unmatched} & {int(labels[p]) for p, _ in pairs}:
            return {}
        return shared_of_pairs(self._map_segs[vis], det, pairs, unmatched, labels, self.angle_thresh_deg,
                               self.search_margin_m)

    def _record(self, obs: Observation, k: int, d: FloatArray) -> None:
        """Fill ``obs`` of map line ``k`` (index into ``_ids``) with the detection ``d`` ((2, 2) map frame).

        Offsets and angle are measured against the line, or against the stacked twin of its painted line
        that lies nearest the detection: one painted line drawn twice is "here" when the paint is on either.
        """
        twins = self.painted.twins[k]
        ref = k if not twins else min(
            [k, *twins], key=lambda r: (float(mean_perp_distance(d[None], self._map_segs[r][None])[0, 0]), r)
        )
        obs.matched = True
        obs.perp_offset_m, obs.along_offset_m, obs.angle_deg = self._measures[ref].measure(d)
        obs.detection = d.copy()

    def _traffic_stops(self, k: int, stopped: Sequence[tuple[float, float, float]]) -> bool:
        """A stationary vehicle 0.5-10 m upstream of map line ``k`` (index into ``_ids``), heading its way."""
        heading = self.hdmap.stop_lines[self._ids[k]].heading_rad
        if not math.isfinite(heading):
            return False
        return vehicle_waiting(self._map_segs[k], heading, stopped)

    def _vehicle_crossings(self, frame: FrameDetections) -> None:
        """A tracked vehicle moving (> 3 m/s) in two frames at most MAX_PAIR_S apart, on either side of a line.

        Stopping at a sign takes longer than that, so such a vehicle drove over the line without stopping.
        """
        for tid, x, y, vx, vy in frame.moving_xyv:
            key = (frame.log, tid)
            prev = self._last_moving.get(key)
            self._last_moving[key] = (frame.stamp_ns, x, y)
            if prev is None or not 0 < frame.stamp_ns - prev[0] <= MAX_PAIR_S * 1e9:
                continue
            a, b = np.array(prev[1:]), np.array([x, y])
            step = b - a
            if float(np.hypot(*step)) > 25.0:  # an id switch, not one vehicle
                continue
            for k in self._near_lines(a, b):
                sid = self._ids[k]
                heading = self.hdmap.stop_lines[sid].heading_rad
                if not math.isfinite(heading):
                    continue
                h = np.array([math.cos(heading), math.sin(heading)])
                mid, u, half = _line_axes(self._map_segs[k])
                sa, sb = float((a - mid) @ h), float((b - mid) @ h)
                if not (sa < 0 <= sb) or float(step @ h) < 0.7 * float(np.hypot(*step)):
                    continue
                t = -sa / (sb - sa)
                if abs(float((a + t * step - mid) @ u)) <= half:
                    speed = min(float(np.hypot(vx, vy)), float(np.hypot(*step)) / ((frame.stamp_ns - prev[0]) / 1e9))
                    self.vehicle_crossings[sid].append(Crossing(frame.log, frame.stamp_ns, speed))

    def _near_lines(self, a: FloatArray, b: FloatArray) -> list[int]:
        """Indices of map lines whose box comes within 2 m of the segment a-b's box."""
        if not len(self._map_segs):
            return []
        lo, hi = np.minimum(a, b) - 2.0, np.maximum(a, b) + 2.0
        return np.flatnonzero(np.all(self._seg_max >= lo, axis=1) & np.all(self._seg_min <= hi, axis=1)).tolist()

    def add_ego_trace(self, log: str, trace: FloatArray) -> None:
        """Record where the ego (N, 3: t_s, x_m, y_m, every sweep) drove over map stop lines, and how fast."""
        if trace.shape[0] < 2:
            return
        lo, hi = trace[:, 1:3].min(axis=0) - APPROACH_M, trace[:, 1:3].max(axis=0) + APPROACH_M
        for k, sid in enumerate(self._ids):
            seg = self._map_segs[k]
            if np.any(seg.min(axis=0) > hi) or np.any(seg.max(axis=0) < lo):
                continue
            for t_s, v in line_crossings(trace, seg, self.hdmap.stop_lines[sid].heading_rad):
                self.crossings[sid].append(Crossing(log, int(round(t_s * 1e9)), v))



def signed_angle_deg(ref: FloatArray, seg: FloatArray) -> float:
    """Signed acute angle (degrees, (-90, 90]) from the (2, 2) ``ref`` line to ``seg``."""
    a = math.atan2(*(ref[1] - ref[0])[::-1])
    b = math.atan2(*(seg[1] - seg[0])[::-1])
    d = (b - a + math.pi / 2) % math.pi - math.pi / 2
    return math.degrees(d if d != -math.pi / 2 else math.pi / 2)
