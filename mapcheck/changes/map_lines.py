"""Decisions about the map's own stop lines: confirmed, moved, missing or unobserved, each with a confidence."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from mapcheck.changes.evidence import DetectionRates, EvidenceAccumulator, Observation
from mapcheck.changes.findings import DecisionParams, Finding
from mapcheck.changes.geometry import fit_observed, perp_at_centre, shifted_line
from mapcheck.changes.posterior import posterior, worn_plausible
from mapcheck.hdmap import HDMap
from mapcheck.typing import FloatArray

STOP_SUBTYPES = frozenset({"traffic_sign", "right_of_way"})
NO_STOP_SUBTYPES = frozenset({"traffic_light", "crosswalk"})  # green light / no pedestrian: driving on is normal


def _frames(obs: Sequence[Observation]) -> tuple[tuple[str, ...], int | None, int | None]:
    logs = tuple(sorted({o.log for o in obs}))
    stamps = [o.stamp_ns for o in obs]
    return logs, (min(stamps) if stamps else None), (max(stamps) if stamps else None)


def line_finding(sid: int, acc: EvidenceAccumulator, rates: DetectionRates, p: DecisionParams) -> Finding:
    """The finding about map stop line ``sid`` from its observations (see ``mapcheck.changes.decide``).

    A confirmed or moved line that the map draws twice (stacked twins of one painted line) says so in its note.
    """
    f = _line_finding(sid, acc, rates, p)
    twins = acc.twin_ids(sid)
    if twins and not f.note and f.finding in ("confirmed", "moved"):
        names = ", ".join(str(t) for t in twins)
        return replace(f, note=f"the map draws this painted line more than once (also stop line {names})")
    return f


def _line_finding(sid: int, acc: EvidenceAccumulator, rates: DetectionRates, p: DecisionParams) -> Finding:
    sl = acc.hdmap.stop_lines[sid]
    obs = acc.observations[sid]
    logs, first, last = _frames(obs)
    bins = [o.bin for o in obs]
    here = [o.matched and abs(perp_at_centre(o)) <= p.moved_threshold_m for o in obs]
    away = [o for o in obs if o.matched and abs(perp_at_centre(o)) > p.moved_threshold_m]
    base = Finding(
        finding="unobserved",
        stop_line_id=sid,
        intersection_id=sl.intersection_id,
        confidence=0.0,
        observations=len(obs),
        detections=sum(o.matched for o in obs),
        map_xy_m=sl.xy_m,
        observed_xy_m=None,
        logs=logs,
        first_seen_ns=first,
        last_seen_ns=last,
    )
    if len(obs) < p.min_observations:
        return replace(base, note="too few observations")
    throughs = drive_throughs(sid, acc, p)
    through_llr = min(throughs, p.max_through_evidence) * math.log(p.p_through_present / p.p_through_absent)
    p_here = posterior(bins, here, rates, extra_llr=through_llr)
    stops = sum(o.traffic_stop for o in obs)
    if away:
        moved = _moved(base, sl.xy_m, obs, away, p_here, stops, rates, p)
        if moved is not None:
            return moved
    if p_here >= p.decide_p:
        return _confirmed(base, sl.xy_m, obs, p_here, p)
    if p_here <= 1.0 - p.decide_p:
        return _not_there(base, obs, p_here, stops, throughs, rates, p)
    return replace(base, confidence=max(p_here, 1 - p_here), note="inconclusive")


def _moved(
    base: Finding,
    map_xy: FloatArray,
    obs: Sequence[Observation],
    away: Sequence[Observation],
    p_here: float,
    stops: int,
    rates: DetectionRates,
    p: DecisionParams,
) -> Finding | None:
    """"moved" when the matches away from the map line agree on one offset and beat "here"; else None."""
    perps = np.array([perp_at_centre(o) for o in away])
    med = float(np.median(perps))
    consistent = [o for o in away if abs(perp_at_centre(o) - med) <= p.max_offset_spread_m]
    spread = float(np.median(np.abs(perps - med)))
    ids = {id(o) for o in consistent}
    moved_mask = [id(o) in ids for o in obs]  # as `o in consistent`, without comparing every pair
    p_moved = posterior([o.bin for o in obs], moved_mask, rates)
    # Worn paint that moved: rarely detected, but always at one offset, never here, and traffic stops there.
    worn_moved = (
        len(consistent) >= p.min_worn_moved
        and p_here <= 1.0 - p.decide_p
        and stops >= p.min_traffic_stops
        and p_moved > p_here
    )
    if not ((p_moved >= p.decide_p or worn_moved) and spread <= p.max_offset_spread_m and p_moved > p_here):
        return None
    perp_c, ang, hint = fit_observed(map_xy, consistent)
    new_xy, off = shifted_line(map_xy, perp_c, ang, hint)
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


def _confirmed(
    base: Finding, map_xy: FloatArray, obs: Sequence[Observation], p_here: float, p: DecisionParams
) -> Finding:
    """"confirmed", placed at the median offset and angle of the matches at the map line."""
    hits = [o for o in obs if o.matched and abs(perp_at_centre(o)) <= p.moved_threshold_m]
    perp = float(np.median([perp_at_centre(o) for o in hits])) if hits else 0.0
    ang = float(np.median([o.angle_deg for o in hits])) if hits else 0.0
    obs_xy, off = shifted_line(map_xy, perp, ang)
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


def _not_there(
    base: Finding,
    obs: Sequence[Observation],
    p_here: float,
    stops: int,
    throughs: int,
    rates: DetectionRates,
    p: DecisionParams,
) -> Finding:
    """"missing", unless worn paint explains the misses (traffic waits there, or never seen close)."""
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


def always_stop(hdmap: HDMap, sid: int) -> bool:
    """True when a sign governs the line and no light or crosswalk does: every vehicle must stop at it."""
    sl = hdmap.stop_lines[sid]
    regs = hdmap.regulatory_elements
    kinds = {regs[r].subtype for r in sl.regulatory_element_ids if r in regs}
    return bool(kinds & STOP_SUBTYPES) and not kinds & NO_STOP_SUBTYPES


def drive_throughs(sid: int, acc: EvidenceAccumulator, p: DecisionParams) -> int:
    """How often the ego drove over an always-stop line without slowing below drive_through_mps."""
    if not always_stop(acc.hdmap, sid):
        return 0
    ego = sum(1 for c in acc.crossings.get(sid, []) if c.min_speed_mps > p.drive_through_mps)
    return ego + len(acc.vehicle_crossings.get(sid, []))
