"""Decisions: confirmed | moved | missing | new | unobserved, each with a confidence.

Per map stop line, each observation in range bin b is a Bernoulli trial: detected "here" (matched within
``moved_threshold_m`` of the map line) or not. With the model's measured per-bin recall r_b and false rate f_b
(``DetectionRates``), "the paint is here" is a mixture of intact paint (detected with r_b) and worn paint
(detected with r_b times a factor), "it is not" has detections at f_b; the posterior with an even prior is the
logistic of the log-likelihood ratio. The same test on the matches with a consistent offset beyond the
threshold gives "moved"; a line with a posterior under ``1 - decide_p`` is "missing"; too little evidence
either way is "unobserved".
Unmatched detections are clustered across frames (midpoints within ``cluster_radius_m`` and orientation
within ``cluster_angle_deg``); a cluster is tested against the frames in which its place was in view and
becomes "new". A line that would be "missing" but at which traffic was seen waiting stays "unobserved" (worn
paint, not a removed line); likewise a rarely detected candidate at which traffic waits is tested as worn
paint. The ego's own driving is evidence too: each time it drove over a line that a sign governs (and no light
or crosswalk) without slowing below ``drive_through_mps`` over the approach, the likelihood ratio
present : absent is multiplied by ``p_through_present / p_through_absent`` (at most ``max_through_evidence``
times), so a never-detected sign line the ego did not stop at reads as gone. A missing map line with a new
cluster of the same orientation within ``pair_radius_m`` is one "moved" finding, not a missing and a new.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from mapcheck.changes.evidence import (
    Candidate,
    DetectionRates,
    EvidenceAccumulator,
    Observation,
    signed_angle_deg,
    vehicle_waiting,
)
from mapcheck.evaluate import BIN_EDGES_M, bin_index
from mapcheck.lines import Segment
from mapcheck.typing import FloatArray

FINDINGS = ("confirmed", "moved", "missing", "new", "unobserved")


@dataclass(frozen=True)
class DecisionParams:
    """Thresholds of the decision rule (config section [validate])."""

    moved_threshold_m: float = 0.5
    decide_p: float = 0.95
    min_observations: int = 3
    max_offset_spread_m: float = 0.35
    cluster_radius_m: float = 2.0
    cluster_angle_deg: float = 12.0
    pair_radius_m: float = 8.0
    min_cluster_frames: int = 2
    min_traffic_stops: int = 2  # frames with traffic waiting at an undetected line that keep it from "missing"
    drive_through_mps: float = 2.5  # the ego crossed a sign-controlled line never slower than this: it did not stop
    p_through_present: float = 0.05  # P(the ego drives through without stopping | the stop line is there)
    p_through_absent: float = 0.8  # P(... | there is no stop line)
    max_through_evidence: int = 2  # drive-throughs counted at most (they are not independent of the route)
    duplicate_perp_m: float = 2.5  # a new cluster this close along a known line is more of that line's paint
    min_new_length_m: float = 1.5  # a stop line spans at least half a lane
    rotated_perp_m: float = 1.5  # a new cluster centred this close on known paint ...
    rotated_angle_deg: float = 35.0  # ... and rotated up to this against it is that paint
    close_bins: int = 1  # "missing" needs an observation in the first this many range bins (or a drive-through)
    min_worn_moved: int = 3  # consistent detections that make a rarely seen line with traffic at it "moved"
    close_worn_factor: float = 0.5  # worn paint within 10 m is detected at >= this fraction of the bin's recall
    worn_floor_p: float = 1e-3  # below this P(every close look missed worn paint), waiting traffic is not "worn paint"


@dataclass(frozen=True)
class Finding:
    """One finding about a map stop line or a new line; geometries are (K, 2) map-frame polylines."""

    finding: str
    stop_line_id: int | None
    intersection_id: str
    confidence: float
    observations: int
    detections: int
    map_xy_m: FloatArray | None
    observed_xy_m: FloatArray | None
    offset_m: float = 0.0
    offset_xy_m: tuple[float, float] = (0.0, 0.0)
    angle_deg: float = 0.0
    logs: tuple[str, ...] = ()
    first_seen_ns: int | None = None
    last_seen_ns: int | None = None
    decisive_frames: tuple[tuple[str, int], ...] = field(default_factory=tuple)
    note: str = ""

    @property
    def match_rate(self) -> float:
        """Detections per observation (0 when never observed)."""
        return self.detections / self.observations if self.observations else 0.0


def _loglik(bins: Sequence[int], detected: Sequence[bool], rate: Sequence[float]) -> float:
    out = 0.0
    for b, d in zip(bins, detected, strict=True):
        if b >= 0:
            p = min(max(rate[b], 1e-6), 1.0 - 1e-6)
            out += math.log(p) if d else math.log(1.0 - p)
    return out


def posterior(
    bins: Sequence[int], detected: Sequence[bool], rates: DetectionRates, worn: bool = True, extra_llr: float = 0.0
) -> float:
    """P(paint present | per-frame detections) with an even prior.

    "Present" is a mixture: worn paint (``rates.faint_fraction`` of lines) is detected at
    ``rates.faint_recall_factor`` times the bin's recall, so a rarely detected line reads as worn, not gone.
    ``worn=False`` drops that component (for candidate new lines, where rare detections are more likely noise).
    ``extra_llr`` adds independent evidence (log-likelihood ratio present : absent), e.g. the ego's behaviour.
    """
    faint = [r * rates.faint_recall_factor for r in rates.recall]
    l_full = _loglik(bins, detected, rates.recall)
    l_faint = _loglik(bins, detected, faint)
    l_absent = _loglik(bins, detected, rates.false_rate)
    w = rates.faint_fraction if worn else 0.0
    m = max(l_full, l_faint)
    l_present = m + math.log(max((1 - w) * math.exp(l_full - m) + w * math.exp(l_faint - m), 1e-300))
    llr = max(-50.0, min(50.0, l_present - l_absent + extra_llr))
    return 1.0 / (1.0 + math.exp(-llr))


def _frames(obs: Sequence[Observation]) -> tuple[tuple[str, ...], int | None, int | None]:
    logs = tuple(sorted({o.log for o in obs}))
    stamps = [o.stamp_ns for o in obs]
    return logs, (min(stamps) if stamps else None), (max(stamps) if stamps else None)


def _shifted(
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


def _perp_at_centre(o: Observation) -> float:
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


def _fit_observed(map_xy: FloatArray, obs: Sequence[Observation]) -> tuple[float, float, FloatArray | None]:
    """(perp_m, angle_deg, centre) of the line through the detections' endpoints (total least squares).

    Each frame sees the paint from elsewhere and often only in part, but every detection lies on it: one fit over
    the nearest ones (within NEAR_FIT_M, at least NEAR_FIT_MIN) fixes its orientation better than the median of
    per-frame angles. ``perp_m`` is where the fitted line crosses the map line's centre normal (left
    positive); ``angle_deg`` its angle to the map line.
    ``centre`` is the median midpoint of those near detections that cover at least 80 % of the map line's
    length (whole views of the paint; None when there are none). Falls back to the medians with fewer than two
    detections.
    """
    medians = (float(np.median([_perp_at_centre(o) for o in obs])), float(np.median([o.angle_deg for o in obs])))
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


def _line_finding(sid: int, acc: EvidenceAccumulator, rates: DetectionRates, p: DecisionParams) -> Finding:
    sl = acc.hdmap.stop_lines[sid]
    obs = acc.observations[sid]
    logs, first, last = _frames(obs)
    bins = [o.bin for o in obs]
    here = [o.matched and abs(_perp_at_centre(o)) <= p.moved_threshold_m for o in obs]
    away = [o for o in obs if o.matched and abs(_perp_at_centre(o)) > p.moved_threshold_m]
    n_det = sum(o.matched for o in obs)
    base = Finding(
        "unobserved",
        sid,
        sl.intersection_id,
        0.0,
        len(obs),
        n_det,
        sl.xy_m,
        None,
        logs=logs,
        first_seen_ns=first,
        last_seen_ns=last,
    )
    if len(obs) < p.min_observations:
        return replace(base, note="too few observations")
    throughs = _drive_throughs(sid, acc, p)
    through_llr = min(throughs, p.max_through_evidence) * math.log(p.p_through_present / p.p_through_absent)
    p_here = posterior(bins, here, rates, extra_llr=through_llr)
    stops = sum(o.traffic_stop for o in obs)
    if away:
        perps = np.array([_perp_at_centre(o) for o in away])
        med = float(np.median(perps))
        consistent = [o for o in away if abs(_perp_at_centre(o) - med) <= p.max_offset_spread_m]
        spread = float(np.median(np.abs(perps - med)))
        moved_mask = [o in consistent for o in obs]
        p_moved = posterior(bins, moved_mask, rates)
        # Worn paint that moved: rarely detected, but always at one offset, never here, and traffic stops there.
        worn_moved = (
            len(consistent) >= p.min_worn_moved
            and p_here <= 1.0 - p.decide_p
            and stops >= p.min_traffic_stops
            and p_moved > p_here
        )
        if (p_moved >= p.decide_p or worn_moved) and spread <= p.max_offset_spread_m and p_moved > p_here:
            perp_c, ang, hint = _fit_observed(sl.xy_m, consistent)
            new_xy, off = _shifted(sl.xy_m, perp_c, ang, hint)
            return replace(
                base,
                finding="moved",
                confidence=p_moved,
                observed_xy_m=new_xy,
                offset_m=float(np.hypot(*off)),
                offset_xy_m=off,
                angle_deg=ang,
                decisive_frames=tuple((o.log, o.stamp_ns) for o in consistent[:3]),
                note="" if p_moved >= p.decide_p else (
                    f"worn paint: detected {len(consistent)} times, always {abs(perp_c):.1f} m off; traffic "
                    f"stopped there in {stops} frames"
                ),
            )
    if p_here >= p.decide_p:
        hits = [o for o in obs if o.matched and abs(_perp_at_centre(o)) <= p.moved_threshold_m]
        perp = float(np.median([_perp_at_centre(o) for o in hits])) if hits else 0.0
        ang = float(np.median([o.angle_deg for o in hits])) if hits else 0.0
        obs_xy, off = _shifted(sl.xy_m, perp, ang)
        return replace(
            base,
            finding="confirmed",
            confidence=p_here,
            observed_xy_m=obs_xy,
            offset_m=abs(perp),
            offset_xy_m=off,
            angle_deg=ang,
            decisive_frames=tuple((o.log, o.stamp_ns) for o in hits[:1]),
        )
    if p_here <= 1.0 - p.decide_p:
        if stops >= p.min_traffic_stops and worn_plausible(obs, rates, p):
            return replace(
                base,
                confidence=p_here,
                note=f"paint not detected, but traffic stopped at the line in {stops} frames: worn paint?",
            )
        if not throughs and not any(o.bin < p.close_bins for o in obs):
            return replace(
                base,
                confidence=p_here,
                note="not detected, but never seen within 10 m, where even worn paint shows: worn paint?",
            )
        misses = [o for o in obs if not o.matched]
        misses.sort(key=lambda o: o.range_m)
        note = f"vehicles (the ego incl.) drove over it {throughs} time(s) without stopping" if throughs else ""
        return replace(
            base,
            finding="missing",
            confidence=1.0 - p_here,
            decisive_frames=tuple((o.log, o.stamp_ns) for o in misses[:3]),
            note=note,
        )
    return replace(base, confidence=max(p_here, 1 - p_here), note="inconclusive")


def worn_plausible(obs: Sequence[Observation], rates: DetectionRates, p: DecisionParams) -> bool:
    """Could worn paint explain a line that was never detected? Not when it was missed often within 10 m.

    Worn paint shows up close (tools/measure_faint.py: 0.95 of the bin's recall within 10 m on the validation
    towns; ``close_worn_factor`` assumes half that), so k close misses have probability
    (1 - recall[0] * close_worn_factor)^k if the paint is there; below ``worn_floor_p`` traffic waiting there
    (vehicles also yield at junctions without a line) does not keep the line from "missing".
    """
    k = sum(1 for o in obs if o.bin == 0 and not o.matched)
    r0 = min(max(rates.recall[0] * p.close_worn_factor, 0.0), 1.0)
    return (1.0 - r0) ** k >= p.worn_floor_p


STOP_SUBTYPES = frozenset({"traffic_sign", "right_of_way"})
NO_STOP_SUBTYPES = frozenset({"traffic_light", "crosswalk"})  # green light / no pedestrian: driving on is normal


def always_stop(hdmap: Any, sid: int) -> bool:
    """True when a sign governs the line and no light or crosswalk does: every vehicle must stop at it."""
    sl = hdmap.stop_lines[sid]
    regs = hdmap.regulatory_elements
    kinds = {regs[r].subtype for r in sl.regulatory_element_ids if r in regs}
    return bool(kinds & STOP_SUBTYPES) and not kinds & NO_STOP_SUBTYPES


def _drive_throughs(sid: int, acc: EvidenceAccumulator, p: DecisionParams) -> int:
    """How often the ego drove over an always-stop line without slowing below drive_through_mps."""
    if not always_stop(acc.hdmap, sid):
        return 0
    ego = sum(1 for c in acc.crossings.get(sid, []) if c.min_speed_mps > p.drive_through_mps)
    return ego + len(acc.vehicle_crossings.get(sid, []))


def same_paint(a: FloatArray, b: FloatArray, perp_m: float, angle_deg: float) -> bool:
    """True when line ``b`` lies along line ``a`` (two detections of one painted line).

    Along means: its midpoint within ``perp_m`` of a's axis, parallel within ``angle_deg``, and overlapping a
    along the axis (0.5 m of slack).
    """
    a2, b2 = a[[0, -1]], b[[0, -1]]
    length = float(np.hypot(*(a2[1] - a2[0])))
    if length < 1e-6:
        return False
    if max(_point_segment_m(q, a2) for q in b2) <= 0.6:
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
    return _point_segment_m(b2.mean(axis=0), a2) <= perp_m and abs(signed_angle_deg(a2, b2)) <= angle_deg


def _point_segment_m(q: FloatArray, seg: FloatArray) -> float:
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
    near = min(min(_point_segment_m(q, a2) for q in b2), min(_point_segment_m(q, b2) for q in a2))
    return near <= reach_m


def _distinct_new(new: list[Finding], findings: dict[int, Finding], p: DecisionParams) -> list[Finding]:
    """New lines that are not a second detection of known paint.

    Dropped: a cluster shorter than ``min_new_length_m``; a cluster along a map line that is not missing (a
    fragment or offset duplicate of it, or of its observed position), centred on one but rotated by up to
    ``rotated_angle_deg`` (the same paint, its detections rotated), or running across one within 1.5 m (a lane
    marking meeting it); and a cluster along a stronger new one (two fragments of one new line).
    """
    known = []
    for f in findings.values():
        if f.finding == "missing":
            continue
        for g in (f.map_xy_m, f.observed_xy_m if f.finding in ("moved", "confirmed") else None):
            if g is not None:
                known.append(g)
    kept: list[Finding] = []
    for nf in sorted(new, key=lambda f: (-f.detections, -f.confidence)):
        assert nf.observed_xy_m is not None
        g = nf.observed_xy_m
        if float(np.hypot(*(g[-1] - g[0]))) < p.min_new_length_m:
            continue
        if any(same_paint(k, g, p.duplicate_perp_m, p.cluster_angle_deg) or meets_across(k, g)
               or rotated_on(k, g, p.rotated_perp_m, p.rotated_angle_deg) for k in known):
            continue
        if any(same_paint(k.observed_xy_m, g, 1.0, p.cluster_angle_deg) for k in kept if k.observed_xy_m is not None):
            continue
        kept.append(nf)
    order = {id(f): k for k, f in enumerate(new)}
    return sorted(kept, key=lambda f: order[id(f)])


def _cluster(cands: Sequence[Candidate], p: DecisionParams) -> list[list[int]]:
    """Greedy, deterministic clustering of candidate segments by midpoint and orientation."""
    if not cands:
        return []
    segs = np.array([c.segment for c in cands])
    mids = segs.mean(axis=1)
    ori = np.mod(np.arctan2(segs[:, 1, 1] - segs[:, 0, 1], segs[:, 1, 0] - segs[:, 0, 0]), np.pi)
    order = np.lexsort((mids[:, 1], mids[:, 0]))
    label = -np.ones(len(cands), dtype=np.int64)
    clusters: list[list[int]] = []
    centers: list[tuple[FloatArray, float]] = []
    for i in order:
        best, best_d = -1, math.inf
        for k, (c, o) in enumerate(centers):
            d = float(np.hypot(*(mids[i] - c)))
            da = abs((ori[i] - o + math.pi / 2) % math.pi - math.pi / 2)
            if d <= p.cluster_radius_m and math.degrees(da) <= p.cluster_angle_deg and d < best_d:
                best, best_d = k, d
        if best < 0:
            clusters.append([int(i)])
            centers.append((mids[i].copy(), float(ori[i])))
            label[i] = len(clusters) - 1
        else:
            clusters[best].append(int(i))
            members = clusters[best]
            centers[best] = (mids[members].mean(axis=0), centers[best][1])
    return clusters


def _cluster_geometry(cands: Sequence[Candidate], members: Sequence[int]) -> FloatArray:
    """A robust line for a cluster: median midpoint and orientation, median length."""
    segs = np.array([cands[i].segment for i in members])
    mids = segs.mean(axis=1)
    d = segs[:, 1] - segs[:, 0]
    ori = np.mod(np.arctan2(d[:, 1], d[:, 0]), np.pi)
    ref = ori[0]
    ori = ref + (ori - ref + math.pi / 2) % math.pi - math.pi / 2
    theta = float(np.median(ori))
    length = float(np.median(np.hypot(d[:, 0], d[:, 1])))
    c = np.median(mids, axis=0)
    u = np.array([math.cos(theta), math.sin(theta)])
    return np.array([c - 0.5 * length * u, c + 0.5 * length * u])


def decide(
    acc: EvidenceAccumulator, rates: DetectionRates | None = None, params: DecisionParams | None = None
) -> list[Finding]:
    """All findings: one per map stop line, plus new lines; deterministic order (map lines by id, then new)."""
    rates = rates or DetectionRates()
    p = params or DecisionParams()
    findings = {sid: _line_finding(sid, acc, rates, p) for sid in sorted(acc.observations)}
    new: list[Finding] = []
    cands = acc.candidates
    for members in _cluster(cands, p):
        frames = {(cands[i].log, cands[i].stamp_ns) for i in members}
        if len(frames) < p.min_cluster_frames:
            continue
        geom = _cluster_geometry(cands, members)
        seen_bins: list[int] = []
        seen_det: list[bool] = []
        waits = 0
        for log, stamp, pose in acc.poses:
            vis, rng = acc.in_view(geom[None], pose)
            if vis[0]:
                seen_bins.append(int(bin_index(rng, BIN_EDGES_M)[0]))
                seen_det.append((log, stamp) in frames)
                waits += vehicle_waiting(geom, None, acc.stopped.get((log, stamp), ()))
        if len(seen_bins) < p.min_observations:
            continue
        prob = posterior(seen_bins, seen_det, rates, worn=False)
        note = ""
        if prob < p.decide_p and waits >= p.min_traffic_stops:
            # Rarely detected, but traffic waits there: faint paint is as plausible as for a map line.
            prob = posterior(seen_bins, seen_det, rates, worn=True)
            note = f"faint paint; traffic stopped before it in {waits} frames"
        if prob < p.decide_p:
            continue
        stamps = sorted(s for _, s in frames)
        new.append(
            Finding(
                "new",
                None,
                "",
                prob,
                len(seen_bins),
                len(frames),
                None,
                geom,
                logs=tuple(sorted({lg for lg, _ in frames})),
                first_seen_ns=stamps[0],
                last_seen_ns=stamps[-1],
                decisive_frames=tuple(sorted(frames))[:3],
                note=note,
            )
        )
    new = _distinct_new(new, findings, p)
    # A missing map line beside a new line of the same orientation is one moved line.
    for sid, f in list(findings.items()):
        if f.finding != "missing" or f.map_xy_m is None:
            continue
        ref = f.map_xy_m[[0, -1]]
        mid = ref.mean(axis=0)
        best, best_d = None, math.inf
        for nf in new:
            assert nf.observed_xy_m is not None
            d = float(np.hypot(*(nf.observed_xy_m.mean(axis=0) - mid)))
            if (
                d <= p.pair_radius_m
                and abs(signed_angle_deg(ref, nf.observed_xy_m)) <= p.cluster_angle_deg
                and d < best_d
            ):
                best, best_d = nf, d
        if best is None:
            continue
        assert best.observed_xy_m is not None
        u = (ref[1] - ref[0]) / max(float(np.hypot(*(ref[1] - ref[0]))), 1e-9)
        n = np.array([-u[1], u[0]])
        perp = float((best.observed_xy_m.mean(axis=0) - mid) @ n)
        ang = signed_angle_deg(ref, best.observed_xy_m)
        new_xy, off = _shifted(f.map_xy_m, perp, ang, best.observed_xy_m.mean(axis=0))
        findings[sid] = Finding(
            "moved",
            sid,
            f.intersection_id,
            min(f.confidence, best.confidence),
            f.observations,
            best.detections,
            f.map_xy_m,
            new_xy,
            float(np.hypot(*off)),
            off,
            ang,
            tuple(sorted(set(f.logs) | set(best.logs))),
            f.first_seen_ns,
            f.last_seen_ns,
            best.decisive_frames,
            note="paired missing + new",
        )
        new.remove(best)
    # New lines get the intersection of the nearest map stop line.
    out = list(findings.values())
    mids = {sid: sl.midpoint_m for sid, sl in acc.hdmap.stop_lines.items()}
    for k, nf in enumerate(sorted(new, key=_place)):
        assert nf.observed_xy_m is not None
        c = nf.observed_xy_m.mean(axis=0)
        near = min(mids, key=lambda s: float(np.hypot(*(mids[s] - c)))) if mids else None
        iid = (
            acc.hdmap.stop_lines[near].intersection_id
            if near is not None and float(np.hypot(*(mids[near] - c))) < 40.0
            else f"new-{k + 1}"
        )
        out.append(replace(nf, intersection_id=iid))
    return out


def _place(f: Finding) -> tuple[float, float]:
    xy = f.observed_xy_m if f.observed_xy_m is not None else f.map_xy_m
    assert xy is not None
    c = xy.mean(axis=0)
    return (round(float(c[0]), 3), round(float(c[1]), 3))


def to_segment(xy: FloatArray) -> Segment:
    """The chord of a finding's polyline as a map-frame Segment."""
    return Segment.from_polyline(xy, frame="map")
