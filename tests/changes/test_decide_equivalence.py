"""The batched evidence and decision paths give exactly what the straightforward frame-by-frame code gives.

The reference here is the plain algorithm: per frame, the map lines in view by ``in_view``, Algorithm 1
(``associate``) on them and on the lines out of view, ``shared_matches``, ``line_offsets`` and
``signed_angle_deg``; per new-line cluster, ``in_view`` at every pose; clustering by scanning every centre.
Seeded random evidence on a small map with per-lane and stacked lines, moved, missing and new paint,
fragments, duplicates, false alarms, lines at the edge of the view and vehicles; every field must match to
the bit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import fields, is_dataclass
from typing import Any

import numpy as np
import pytest

import mapcheck.changes.batch as batch
import mapcheck.changes.new_lines as new_lines
from mapcheck.changes import DetectionRates, EvidenceAccumulator, FrameDetections, decide
from mapcheck.changes.batch import LineMeasure, LineTable, PoseIndex, line_in_view, visible_lines
from mapcheck.changes.evidence import Candidate, Observation, signed_angle_deg, vehicle_waiting
from mapcheck.changes.findings import DecisionParams
from mapcheck.detect.association import associate
from mapcheck.detect.bins import BIN_EDGES_M, bin_index, segment_range_m
from mapcheck.detect.painted import line_offsets, painted_groups, shared_matches
from mapcheck.detect.segments import Segment, mean_perp_distance, segments_to_array
from mapcheck.geo import SE2, MapFrame
from mapcheck.grid.spec import GridSpec
from mapcheck.hdmap.model import HDMap, StopLine
from mapcheck.typing import FloatArray

SPEC = GridSpec()


def _map() -> HDMap:
    """Three per-lane lines across a road, a stacked pair, lone lines around; headings for traffic stops."""
    lines = [np.array([[0.0, 3.5 * k], [0.0, 3.5 * (k + 1)]]) for k in range(3)]  # per lane, touching
    lines += [np.array([[40.0, 0.0], [40.0, 3.5]]), np.array([[41.0, 0.2], [41.0, 3.4]])]  # stacked twins
    lines += [np.array([[x, y], [x + 0.3, y + 4.0]]) for x, y in ((-30.0, 20.0), (25.0, -35.0), (70.0, 30.0))]
    lines += [np.array([[10.0, 40.0], [14.0, 40.0]]), np.array([[-25.0, -5.0], [-25.0, -1.5]])]
    stops = {100 + k: StopLine(100 + k, xy, heading_rad=0.0 if k % 2 else float("nan")) for k, xy in enumerate(lines)}
    return HDMap("m.osm", MapFrame.local(), stops, {}, {}, {})


def _world(hd: HDMap) -> list[FloatArray]:
    """The street: line 108 moved 1.5 m, line 109 gone, a new line; the rest as mapped."""
    segs = {sid: sl.xy_m[[0, -1]] for sid, sl in hd.stop_lines.items()}
    segs[108] = segs[108] + np.array([0.0, 1.5])
    del segs[109]
    return [*segs.values(), np.array([[-20.0, -30.0], [-20.0, -26.5]])]


def _frames(hd: HDMap, seed: int, n_logs: int = 12, n_frames: int = 30) -> list[list[FrameDetections]]:
    rng = np.random.default_rng(seed)
    world = _world(hd)
    road = np.array([[0.0, 0.0], [0.0, 10.5]])  # one detection over all three per-lane lines
    logs = []
    for lg in range(n_logs):
        frames = []
        xy, yaw = rng.uniform(-70, 70, 2), rng.uniform(-math.pi, math.pi)
        for k in range(n_frames):
            yaw += rng.normal(0, 0.3)
            xy = xy + 3.0 * np.array([math.cos(yaw), math.sin(yaw)])
            if np.abs(xy).max() > 90:
                xy, yaw = rng.uniform(-50, 50, 2), rng.uniform(-math.pi, math.pi)
            pose = SE2(float(xy[0]), float(xy[1]), float(yaw))
            frames.append(FrameDetections(f"log{lg:02d}", 10**9 * (lg * 1000 + k + 1), pose,
                                          _detections(rng, world, road, xy), *_vehicles(rng, xy, k)))
        logs.append(frames)
    return logs


def _detections(rng: np.random.Generator, world: list[FloatArray], road: FloatArray, xy: FloatArray
                ) -> tuple[Segment, ...]:
    dets: list[FloatArray] = []
    for seg in world:
        if np.hypot(*(seg.mean(axis=0) - xy)) < 75 and rng.random() < 0.7:  # near and beyond the view
            s = seg + rng.normal(0, 0.08, (2, 2))
            if rng.random() < 0.2:  # a fragment
                s = np.stack([s[0], s[0] + rng.uniform(0.3, 0.7) * (s[1] - s[0])])
            dets.append(s)
    if rng.random() < 0.3:
        dets.append(road + rng.normal(0, 0.05, (2, 2)))
    for _ in range(rng.poisson(0.6)):  # false alarms
        p0 = xy + rng.normal(0, 20, 2)
        a = rng.uniform(0, math.pi)
        dets.append(np.stack([p0, p0 + rng.uniform(1, 4) * np.array([math.cos(a), math.sin(a)])]))
    if dets and rng.random() < 0.1:
        dets.append(dets[0].copy())  # a duplicate: an exact tie
    return tuple(Segment(d[0], d[1], frame="map", score=float(rng.uniform(0.5, 1))) for d in dets)


def _vehicles(rng: np.random.Generator, xy: FloatArray, k: int) -> tuple[tuple[Any, ...], tuple[Any, ...]]:
    """Stopped vehicles (one waiting at line 101 now and then), moving ones (track 7 driving over line 101)."""
    stopped = tuple((float(x), float(y), float(rng.uniform(-0.3, 0.3))) for x, y in
                    [(-3.0, 5.0)] * int(rng.random() < 0.3) + [tuple(xy + rng.normal(0, 8, 2))] * rng.poisson(0.3))
    moving = [(7.0, -2.0 + 4.0 * (k % 2), 5.0, 5.0, 0.0)] + [
        (float(t), float(xy[0] + rng.normal(0, 8)), float(xy[1] + rng.normal(0, 8)), 5.0, 0.0)
        for t in range(rng.poisson(0.5))]
    return stopped, tuple(moving)


def _in_view(segs: FloatArray, pose: SE2, max_range_m: float) -> tuple[np.ndarray, FloatArray]:
    """EvidenceAccumulator.in_view as it reads: one pose, every line."""
    ego = pose.inverse().apply(segs.reshape(-1, 2)).reshape(-1, 2, 2)
    inside = SPEC.contains(ego.reshape(-1, 2)).reshape(-1, 2).all(axis=1)
    rng = segment_range_m(ego)
    return inside & (rng < max_range_m), rng


def _reference_evidence(hd: HDMap, logs: Sequence[Sequence[FrameDetections]]) -> EvidenceAccumulator:
    """The evidence frame by frame, as the plain algorithm reads (see the module docstring)."""
    acc = EvidenceAccumulator(hd, SPEC)
    ids = sorted(hd.stop_lines)
    segs = np.array([Segment.from_polyline(hd.stop_lines[i].xy_m).as_array() for i in ids])
    painted = painted_groups(segs)
    for frames in logs:
        for frame in frames:
            acc.poses.append((frame.log, frame.stamp_ns, frame.map_T_ego))
            if frame.stopped_xyh:
                acc.stopped[(frame.log, frame.stamp_ns)] = frame.stopped_xyh
            acc._vehicle_crossings(frame)
            visible, rng = _in_view(segs, frame.map_T_ego, acc.max_range_m)
            vis = np.flatnonzero(visible)
            det = segments_to_array(list(frame.detections))
            result = associate(segs[vis], det, angle_thresh_deg=15.0, margin_m=1.0, max_dist_m=6.0)
            matched = result.match_of_gt()
            shared = shared_matches(segs[vis], det, result, painted.label[vis], 15.0, 6.0)
            bins = bin_index(rng[vis], BIN_EDGES_M)
            for k, gi in enumerate(vis):
                obs = Observation(frame.log, frame.stamp_ns, int(bins[k]), float(rng[gi]))
                d = det[matched[k].pred_index] if k in matched else shared[k].piece if k in shared else None
                if d is not None:
                    ref = min([int(gi), *painted.twins[gi]],
                              key=lambda r: (float(mean_perp_distance(d[None], segs[r][None])[0, 0]), r))
                    obs.matched = True
                    obs.perp_offset_m, obs.along_offset_m, _ = line_offsets(segs[ref], d)
                    obs.angle_deg = signed_angle_deg(segs[ref], d)
                    obs.detection = d.copy()
                if k not in matched and k in shared:
                    obs.via_line_id = ids[int(vis[shared[k].via_index])]
                heading = hd.stop_lines[ids[gi]].heading_rad
                obs.traffic_stop = math.isfinite(heading) and vehicle_waiting(segs[gi], heading, frame.stopped_xyh)
                acc.observations[ids[gi]].append(obs)
            near = set()
            hidden = np.flatnonzero(~visible)
            if len(hidden) and len(det):
                near = {m.pred_index for m in associate(segs[hidden], det, 15.0, 1.0, 1.0).matches}
            for j in result.unmatched_pred:
                if j not in near:
                    acc.candidates.append(Candidate(frame.log, frame.stamp_ns, det[j].copy(),
                                                    float(frame.detections[j].score)))
    return acc


def _reference_cluster(cands: Sequence[Candidate], p: DecisionParams) -> list[list[int]]:
    """Clustering by scanning every centre for every candidate."""
    if not cands:
        return []
    segs = np.array([c.segment for c in cands])
    mids = segs.mean(axis=1)
    ori = np.mod(np.arctan2(segs[:, 1, 1] - segs[:, 0, 1], segs[:, 1, 0] - segs[:, 0, 0]), np.pi)
    clusters: list[list[int]] = []
    centers: list[tuple[FloatArray, float]] = []
    for i in np.lexsort((mids[:, 1], mids[:, 0])):
        best, best_d = -1, math.inf
        for k, (c, o) in enumerate(centers):
            d = float(np.hypot(*(mids[i] - c)))
            da = abs((ori[i] - o + math.pi / 2) % math.pi - math.pi / 2)
            if d <= p.cluster_radius_m and math.degrees(da) <= p.cluster_angle_deg and d < best_d:
                best, best_d = k, d
        if best < 0:
            clusters.append([int(i)])
            centers.append((mids[i].copy(), float(ori[i])))
        else:
            clusters[best].append(int(i))
            centers[best] = (mids[clusters[best]].mean(axis=0), centers[best][1])
    return clusters


def _reference_line_in_view(seg: FloatArray, index: PoseIndex, spec: GridSpec, max_range_m: float
                            ) -> tuple[np.ndarray, FloatArray]:
    """``in_view`` at every pose."""
    seen, rng = [], []
    for k, pose in enumerate(index.poses):
        vis, r = _in_view(seg[None], pose, max_range_m)
        if vis[0]:
            seen.append(k)
            rng.append(float(r[0]))
    return np.array(seen, dtype=np.int64), np.array(rng)


def canon(v: Any) -> Any:
    """A comparable form of ``v``, bit for bit: floats and arrays by their bytes, dataclasses field by field."""
    if isinstance(v, np.ndarray):
        return ("array", v.dtype.str, v.shape, v.tobytes())
    if isinstance(v, float | np.floating):
        return ("float", float(v).hex())
    if isinstance(v, list | tuple):
        return tuple(canon(x) for x in v)
    if isinstance(v, dict):
        return tuple((repr(k), canon(x)) for k, x in sorted(v.items(), key=lambda kv: repr(kv[0])))
    if is_dataclass(v) and not isinstance(v, type):
        return (type(v).__name__, *((f.name, canon(getattr(v, f.name))) for f in fields(v)))
    return v


def _evidence(acc: EvidenceAccumulator) -> Any:
    return canon([acc.observations, acc.candidates, acc.poses, acc.stopped, acc.vehicle_crossings, acc.crossings])


def _fast(hd: HDMap, logs: Sequence[Sequence[FrameDetections]]) -> EvidenceAccumulator:
    acc = EvidenceAccumulator(hd, SPEC)
    for frames in logs:
        acc.add_frames(frames)
    return acc


@pytest.mark.parametrize("seed", [0, 2, 3])
def test_batched_evidence_and_findings_equal_the_plain_algorithm(seed: int, monkeypatch: pytest.MonkeyPatch) -> None:
    hd = _map()
    logs = _frames(hd, seed)
    fast, ref = _fast(hd, logs), _reference_evidence(hd, logs)
    assert _evidence(fast) == _evidence(ref)
    assert any(o.via_line_id is not None for obs in fast.observations.values() for o in obs)  # shared matches
    assert any(o.traffic_stop for obs in fast.observations.values() for o in obs)
    assert fast.candidates and any(fast.vehicle_crossings.values())
    found = decide(fast, DetectionRates())
    monkeypatch.setattr(new_lines, "_cluster", _reference_cluster)
    monkeypatch.setattr(new_lines, "line_in_view", _reference_line_in_view)
    assert canon(found) == canon(decide(ref, DetectionRates()))
    assert {"confirmed", "moved", "missing", "new"} <= {f.finding for f in found}


def test_frames_one_by_one_and_the_exact_fallback_give_the_same_evidence(monkeypatch: pytest.MonkeyPatch) -> None:
    hd = _map()
    logs = _frames(hd, 3, n_logs=4)
    fast = _fast(hd, logs)
    single = EvidenceAccumulator(hd, SPEC)
    for frames in logs:
        for f in frames:
            single.add_frame(f)
    monkeypatch.setattr(batch, "TOLERANCE", 1e9)  # every frame with a pair is "unsure": associate decides
    fallback = _fast(hd, logs)
    assert _evidence(fast) == _evidence(single) == _evidence(fallback) == _evidence(_reference_evidence(hd, logs))


def test_visible_lines_and_measures_are_in_view_and_line_offsets_bit_for_bit() -> None:
    rng = np.random.default_rng(5)
    segs = rng.uniform(-80, 80, (60, 2, 2))
    poses = [SE2(float(x), float(y), float(yaw))
             for x, y, yaw in rng.uniform([-60, -60, -math.pi], [60, 60, math.pi], (40, 3))]
    frame, line, rng_m = visible_lines(LineTable.of(segs), poses, SPEC, 50.0)
    want = [(f, int(i), float(r[i])) for f, p in enumerate(poses) for vis, r in [_in_view(segs, p, 50.0)]
            for i in np.flatnonzero(vis)]
    assert canon(list(zip(frame.tolist(), line.tolist(), rng_m.tolist(), strict=True))) == canon(want)
    assert len(want) > 20
    index = PoseIndex(poses)
    for seg in segs[:10]:
        assert canon(line_in_view(seg, index, SPEC, 50.0)) == canon(_reference_line_in_view(seg, index, SPEC, 50.0))
    for ref, det in zip(segs[:30], segs[30:], strict=True):
        perp, along, _ = line_offsets(ref, det)
        assert canon(LineMeasure.of(ref).measure(det)) == canon((perp, along, signed_angle_deg(ref, det)))
