"""New stop lines: unmatched detections clustered across frames, tested where their place was in view."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from mapcheck.changes.batch import PoseIndex, line_in_view
from mapcheck.changes.evidence import (
    Candidate,
    DetectionRates,
    EvidenceAccumulator,
    signed_angle_deg,
    vehicle_waiting,
)
from mapcheck.changes.findings import DecisionParams, Finding
from mapcheck.changes.geometry import meets_across, rotated_on, same_paint, shifted_line
from mapcheck.changes.posterior import posterior
from mapcheck.detect.bins import BIN_EDGES_M, bin_index
from mapcheck.typing import FloatArray


def new_findings(acc: EvidenceAccumulator, rates: DetectionRates, p: DecisionParams) -> list[Finding]:
    """Clusters of unmatched detections that pass the presence test where their place was in view."""
    new: list[Finding] = []
    cands = acc.candidates
    index: PoseIndex | None = None
    for members in _cluster(cands, p):
        frames = {(cands[i].log, cands[i].stamp_ns) for i in members}
        if len(frames) < p.min_cluster_frames:
            continue
        geom = _cluster_geometry(cands, members)
        if index is None:
            index = PoseIndex([pose for _, _, pose in acc.poses])
        seen, rng = line_in_view(geom, index, acc.spec, acc.max_range_m)  # the poses of acc.in_view, in order
        seen_bins: list[int] = bin_index(rng, BIN_EDGES_M).tolist()
        seen_det: list[bool] = []
        waits = 0
        for k in seen.tolist():
            log, stamp, _ = acc.poses[k]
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
                finding="new",
                stop_line_id=None,
                intersection_id="",
                confidence=prob,
                observations=len(seen_bins),
                detections=len(frames),
                map_xy_m=None,
                observed_xy_m=geom,
                logs=tuple(sorted({lg for lg, _ in frames})),
                first_seen_ns=stamps[0],
                last_seen_ns=stamps[-1],
                decisive_frames=tuple(sorted(frames))[:3],
                note=note,
            )
        )
    return new


def pair_moved(findings: dict[int, Finding], new: list[Finding], p: DecisionParams) -> None:
    """A missing map line beside a new line of the same orientation is one moved line (both updated in place)."""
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
        new_xy, off = shifted_line(f.map_xy_m, perp, ang, best.observed_xy_m.mean(axis=0))
        findings[sid] = replace(
            f,
            finding="moved",
            confidence=min(f.confidence, best.confidence),
            detections=best.detections,
            observed_xy_m=new_xy,
            offset_m=float(np.hypot(*off)),
            offset_xy_m=off,
            angle_deg=ang,
            logs=tuple(sorted(set(f.logs) | set(best.logs))),
            decisive_frames=best.decisive_frames,
            note="paired missing + new",
        )
        new.remove(best)


def place_new(acc: EvidenceAccumulator, new: Sequence[Finding]) -> list[Finding]:
    """New lines, in place order, with the intersection of the nearest map stop line (within 40 m)."""
    out = []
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


def distinct_new(new: list[Finding], findings: dict[int, Finding], p: DecisionParams) -> list[Finding]:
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
    """Greedy, deterministic clustering of candidate segments by midpoint and orientation.

    In midpoint order, each candidate joins the nearest cluster centre within ``cluster_radius_m`` and
    ``cluster_angle_deg`` (the lowest on a tie), else starts a cluster; a centre is its members' mean midpoint.
    Centres are kept in square cells a radius wide, so only the 3 x 3 cells around a candidate are searched.
    """
    if not cands:
        return []
    segs = np.array([c.segment for c in cands])
    mids = segs.mean(axis=1)
    ori = np.mod(np.arctan2(segs[:, 1, 1] - segs[:, 0, 1], segs[:, 1, 0] - segs[:, 0, 0]), np.pi)
    order = np.lexsort((mids[:, 1], mids[:, 0]))
    clusters: list[list[int]] = []
    centers: list[tuple[FloatArray, float]] = []
    cell_m = max(p.cluster_radius_m, 1e-9) * (1.0 + 1e-9)
    cells: dict[tuple[int, int], set[int]] = {}

    def cell(xy: FloatArray) -> tuple[int, int]:
        return math.floor(float(xy[0]) / cell_m), math.floor(float(xy[1]) / cell_m)

    for i in order:
        best, best_d = -1, math.inf
        cx, cy = cell(mids[i])
        near = sorted(k for dx in (-1, 0, 1) for dy in (-1, 0, 1) for k in cells.get((cx + dx, cy + dy), ()))
        for k in near:
            c, o = centers[k]
            d = float(np.hypot(*(mids[i] - c)))
            da = abs((ori[i] - o + math.pi / 2) % math.pi - math.pi / 2)
            if d <= p.cluster_radius_m and math.degrees(da) <= p.cluster_angle_deg and d < best_d:
                best, best_d = k, d
        if best < 0:
            clusters.append([int(i)])
            centers.append((mids[i].copy(), float(ori[i])))
            cells.setdefault(cell(mids[i]), set()).add(len(centers) - 1)
        else:
            clusters[best].append(int(i))
            cells[cell(centers[best][0])].discard(best)
            centers[best] = (mids[clusters[best]].mean(axis=0), centers[best][1])
            cells.setdefault(cell(centers[best][0]), set()).add(best)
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


