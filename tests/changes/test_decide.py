from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from mapcheck.changes import DetectionRates, EvidenceAccumulator, FrameDetections, decide
from mapcheck.changes.posterior import posterior
from mapcheck.detect.segments import Segment
from mapcheck.geo import SE2
from mapcheck.grid.spec import GridSpec
from mapcheck.hdmap import load_map

from ..hdmap.osm_fixtures import OsmBuilder, crossing


def _frames(truth: list[np.ndarray], seed: int, passes: int = 2) -> list[FrameDetections]:
    """Ego drives east then north through the crossing (to 12 m past its centre); detections of truth lines within
    45 m, recall 0.8."""
    rng = np.random.default_rng(seed)
    spec = GridSpec()
    out = []
    for p in range(passes):
        for heading, start in ((0.0, np.array([-70.0, -1.75])), (math.pi / 2, np.array([1.75, -70.0]))):
            u = np.array([math.cos(heading), math.sin(heading)])
            for k in range(33):
                pos = start + u * (k * 2.5)
                pose = SE2(float(pos[0]), float(pos[1]), heading)
                dets = []
                for t in truth:
                    ego = pose.inverse().apply(t)
                    if not spec.contains(ego).all() or np.hypot(*ego.mean(axis=0)) > 45:
                        continue
                    if rng.random() > 0.8:
                        continue
                    noisy = t + rng.normal(0, 0.05, size=(2, 2))
                    dets.append(Segment(noisy[0], noisy[1], frame="map", score=0.9))
                out.append(FrameDetections(f"log{p}", (p * 100 + k) * 10**9 + int(heading * 1000), pose, tuple(dets)))
    return out


@pytest.fixture()
def scene(tmp_path: Path) -> tuple[object, dict[str, int]]:
    b = OsmBuilder()
    ids = crossing(b)
    return load_map(b.write(tmp_path / "m.osm"), origin="49.0,8.4"), ids


def test_confirmed_moved_missing_new(scene: tuple[object, dict[str, int]]) -> None:
    hdmap, ids = scene
    lines = {k: hdmap.stop_lines[ids[f"stop{k}"]].xy_m for k in range(4)}  # type: ignore[attr-defined]
    moved = lines[1] + np.array([0.0, -2.0])  # the approach heading north: 2 m back along its lane
    new_line = np.array([[-30.0, -3.5], [-30.0, 0.0]])  # paint the map lacks, on the eastbound approach
    truth = [lines[0], moved, lines[3], new_line]  # lines[2] is gone from the world: missing
    acc = EvidenceAccumulator(hdmap, GridSpec())  # type: ignore[arg-type]
    acc.add_frames(_frames(truth, seed=1))
    by_id = {f.stop_line_id: f for f in decide(acc)}
    assert by_id[ids["stop0"]].finding == "confirmed"
    assert by_id[ids["stop3"]].finding == "confirmed"
    m = by_id[ids["stop1"]]
    assert m.finding == "moved"
    assert m.offset_m == pytest.approx(2.0, abs=0.15)
    assert m.offset_xy_m[1] == pytest.approx(-2.0, abs=0.15)
    assert m.observed_xy_m is not None and np.abs(m.observed_xy_m - moved).max() < 0.2
    assert by_id[ids["stop2"]].finding == "missing"
    assert by_id[ids["far_stop"]].finding == "unobserved"
    news = [f for f in decide(acc) if f.finding == "new"]
    assert len(news) == 1
    assert news[0].observed_xy_m is not None
    assert np.abs(news[0].observed_xy_m.mean(axis=0) - new_line.mean(axis=0)).max() < 0.3
    assert news[0].intersection_id == by_id[ids["stop0"]].intersection_id


def test_far_moved_line_pairs_missing_and_new(scene: tuple[object, dict[str, int]]) -> None:
    hdmap, ids = scene
    line0 = hdmap.stop_lines[ids["stop0"]].xy_m  # type: ignore[attr-defined]
    moved = line0 + np.array([-7.0, 0.0])  # beyond the 6 m search margin
    acc = EvidenceAccumulator(hdmap, GridSpec())  # type: ignore[arg-type]
    acc.add_frames(_frames([moved], seed=2))
    findings = decide(acc)
    f0 = next(f for f in findings if f.stop_line_id == ids["stop0"])
    assert f0.finding == "moved" and f0.offset_m == pytest.approx(7.0, abs=0.3)
    assert not [f for f in findings if f.finding == "new"]


def test_decisions_are_deterministic(scene: tuple[object, dict[str, int]]) -> None:
    hdmap, ids = scene
    truth = [hdmap.stop_lines[ids[f"stop{k}"]].xy_m for k in range(4)]  # type: ignore[attr-defined]
    runs = []
    for _ in range(2):
        acc = EvidenceAccumulator(hdmap, GridSpec())  # type: ignore[arg-type]
        acc.add_frames(_frames(truth, seed=3))
        runs.append([(f.finding, f.stop_line_id, round(f.confidence, 9)) for f in decide(acc)])
    assert runs[0] == runs[1]
    assert all(f == "confirmed" for f, sid, _ in runs[0] if sid != ids["far_stop"])


def test_posterior_uses_rates() -> None:
    rates = DetectionRates(recall=(0.9,) * 5, precision=(0.9,) * 5)
    assert posterior([0] * 5, [True] * 5, rates) > 0.999
    assert posterior([0] * 40, [False] * 40, rates) < 0.01
    # a few misses could be worn paint: not enough to call the line gone
    assert posterior([0] * 5, [False] * 5, rates) > 0.05
    # rare detections at the map position read as worn paint, not as a removed line
    assert posterior([1] * 30, [True] * 5 + [False] * 25, rates) > 0.95
    weak = DetectionRates(recall=(0.3,) * 5, precision=(0.9,) * 5)
    # a weak detector's misses say less about absence than a strong one's
    assert posterior([4] * 5, [False] * 5, weak) > posterior([4] * 5, [False] * 5, rates)
    assert posterior([], [], rates) == 0.5


def test_traffic_waiting_at_an_undetected_line_keeps_it_from_missing(scene: tuple[object, dict[str, int]]) -> None:
    hdmap, ids = scene
    sl = hdmap.stop_lines[ids["stop0"]]  # type: ignore[attr-defined]
    # eastbound approach: the line is at x = -8; a car waits 3 m before it, facing east
    waiting = ((float(sl.xy_m[:, 0].mean()) - 3.0, float(sl.xy_m[:, 1].mean()), 0.0),)
    centre = sl.xy_m.mean(axis=0)
    # one pass, and only two looks within 10 m (the ego then turned away): few close looks, as at a line that
    # worn paint would explain
    plain = [f for f in _frames([], seed=4, passes=1)
             if np.hypot(*(f.map_T_ego.apply(np.zeros((1, 2)))[0] - centre)) > 7.0]
    with_traffic = [FrameDetections(f.log, f.stamp_ns, f.map_T_ego, f.detections, waiting) for f in plain]
    results = {}
    for name, frames in (("plain", plain), ("traffic", with_traffic)):
        acc = EvidenceAccumulator(hdmap, GridSpec())  # type: ignore[arg-type]
        acc.add_frames(frames)
        close = sum(o.bin == 0 for o in acc.observations[ids["stop0"]])
        assert 1 <= close <= 6
        results[name] = next(f for f in decide(acc) if f.stop_line_id == ids["stop0"])
    assert results["plain"].finding == "missing"
    assert results["traffic"].finding == "unobserved" and "traffic" in results["traffic"].note
    # a car facing the other way, or beyond the line, is no evidence
    wrong_way = ((waiting[0][0], waiting[0][1], math.pi),)
    acc = EvidenceAccumulator(hdmap, GridSpec())  # type: ignore[arg-type]
    acc.add_frames([FrameDetections(f.log, f.stamp_ns, f.map_T_ego, f.detections, wrong_way) for f in plain])
    assert next(f for f in decide(acc) if f.stop_line_id == ids["stop0"]).finding == "missing"
    # two full passes miss it at close range many times: worn paint would have shown, so waiting traffic (vehicles
    # also wait at junctions without a line) does not save it
    acc = EvidenceAccumulator(hdmap, GridSpec())  # type: ignore[arg-type]
    acc.add_frames([FrameDetections(f.log, f.stamp_ns, f.map_T_ego, f.detections, waiting)
                    for f in _frames([], seed=4, passes=2)])
    assert sum(o.bin == 0 for o in acc.observations[ids["stop0"]]) >= 12
    assert next(f for f in decide(acc) if f.stop_line_id == ids["stop0"]).finding == "missing"


def _ego_trace(speed_mps: float, stop_at_x: float | None = None) -> np.ndarray:
    """(N, 3) t_s, x_m, y_m at 10 Hz: eastbound in the right lane from x=-40 to x=20, optionally stopping 2 s."""
    t, x, rows = 0.0, -40.0, []
    stopped = 0.0
    while x < 20.0:
        rows.append((t, x, -1.75))
        if stop_at_x is not None and x >= stop_at_x and stopped < 2.0:
            stopped += 0.1
        else:
            x += speed_mps * 0.1
        t += 0.1
    return np.array(rows)


def test_line_crossings_count_direction_span_and_stops(scene: tuple[object, dict[str, int]]) -> None:
    from mapcheck.changes.evidence import line_crossings

    hdmap, ids = scene
    seg = hdmap.stop_lines[ids["stop0"]].xy_m[[0, -1]]  # type: ignore[attr-defined]
    heading = hdmap.stop_lines[ids["stop0"]].heading_rad  # type: ignore[attr-defined]
    fast = line_crossings(_ego_trace(8.0), seg, heading)
    assert len(fast) == 1 and fast[0][1] == pytest.approx(8.0, abs=0.1)
    stop = line_crossings(_ego_trace(8.0, stop_at_x=-9.5), seg, heading)
    assert len(stop) == 1 and stop[0][1] < 0.1
    backwards = _ego_trace(8.0)[::-1].copy()
    backwards[:, 0] = np.arange(len(backwards)) * 0.1
    assert line_crossings(backwards, seg, heading) == []  # against the line's direction
    aside = _ego_trace(8.0)
    aside[:, 2] = 6.0  # the opposite carriageway, outside the line's span
    assert line_crossings(aside, seg, heading) == []


def test_driving_through_a_sign_line_without_stopping_says_it_is_gone(scene: tuple[object, dict[str, int]]) -> None:
    hdmap, ids = scene
    weak = DetectionRates(recall=(0.3,) * 5, precision=(0.9,) * 5)
    plain = [f for f in _frames([], seed=5, passes=1) if f.map_T_ego.yaw_rad == 0.0][10:16]  # 6 eastbound frames
    results = {}
    for name, trace in (("frames only", None), ("drove through", _ego_trace(8.0)), ("stopped", _ego_trace(8.0, -9.5))):
        acc = EvidenceAccumulator(hdmap, GridSpec())  # type: ignore[arg-type]
        acc.add_frames(plain)
        if trace is not None:
            acc.add_ego_trace("log0", trace)
        results[name] = next(f for f in decide(acc, weak) if f.stop_line_id == ids["stop0"])
    assert results["frames only"].finding == "unobserved"  # a few misses of a weak detector: worn paint?
    assert results["stopped"].finding == "unobserved"
    gone = results["drove through"]
    assert gone.finding == "missing" and "without stopping" in gone.note


def test_faint_new_line_with_traffic_waiting_is_new(scene: tuple[object, dict[str, int]]) -> None:
    hdmap, ids = scene
    truth = [hdmap.stop_lines[ids[f"stop{k}"]].xy_m for k in range(4)]  # type: ignore[attr-defined]
    faint = np.array([[-30.0, -3.5], [-30.0, 0.0]])  # paint the map lacks, on the eastbound approach
    rng = np.random.default_rng(7)
    base = _frames(truth, seed=6)
    with_faint = []
    for f in base:
        ego = f.map_T_ego.inverse().apply(faint)
        seen = GridSpec().contains(ego).all() and np.hypot(*ego.mean(axis=0)) < 45
        dets = f.detections
        if seen and rng.random() < 0.15:  # worn paint: rarely detected
            dets = (*dets, Segment(faint[0] + rng.normal(0, 0.05, 2), faint[1] + rng.normal(0, 0.05, 2), "map", 0.6))
        with_faint.append(FrameDetections(f.log, f.stamp_ns, f.map_T_ego, dets))
    waiting = ((-33.0, -1.75, 0.0),)  # a car 3 m before it, facing east
    results = {}
    for name, frames in (
        ("plain", with_faint),
        ("traffic", [FrameDetections(f.log, f.stamp_ns, f.map_T_ego, f.detections, waiting) for f in with_faint]),
    ):
        acc = EvidenceAccumulator(hdmap, GridSpec())  # type: ignore[arg-type]
        acc.add_frames(frames)
        results[name] = [f for f in decide(acc) if f.finding == "new"]
    assert results["plain"] == []  # rare detections alone could be a confuser
    assert len(results["traffic"]) == 1 and "traffic" in results["traffic"][0].note
    geom = results["traffic"][0].observed_xy_m
    assert geom is not None and np.abs(geom.mean(axis=0) - faint.mean(axis=0)).max() < 0.3


def test_tracked_vehicles_driving_over_a_sign_line_say_it_is_gone(scene: tuple[object, dict[str, int]]) -> None:
    hdmap, ids = scene
    weak = DetectionRates(recall=(0.3,) * 5, precision=(0.9,) * 5)
    plain = [f for f in _frames([], seed=5, passes=1) if f.map_T_ego.yaw_rad == 0.0][10:16]  # 6 eastbound frames
    # stop0 is at x = -8 (eastbound, y in [-3.5, 0]); a car at 8 m/s is at x = -12 in one frame, x = -4 1 s later
    t0 = plain[2].stamp_ns
    car = [(7.0, -12.0, -1.75, 8.0, 0.0), (7.0, -4.0, -1.75, 8.0, 0.0)]
    frames = []
    for f in plain:
        k = (f.stamp_ns - t0) // 10**9
        moving = (car[k],) if k in (0, 1) else ()
        frames.append(FrameDetections(f.log, f.stamp_ns, f.map_T_ego, f.detections, (), moving))
    acc = EvidenceAccumulator(hdmap, GridSpec())  # type: ignore[arg-type]
    acc.add_frames(frames)
    assert len(acc.vehicle_crossings[ids["stop0"]]) == 1
    gone = next(f for f in decide(acc, weak) if f.stop_line_id == ids["stop0"])
    assert gone.finding == "missing" and "without stopping" in gone.note
    # the same car 3 s apart (time enough to stop at the sign) is no evidence
    acc = EvidenceAccumulator(hdmap, GridSpec())  # type: ignore[arg-type]
    late = [FrameDetections(f.log, f.stamp_ns, f.map_T_ego, f.detections, (), (car[0],) if f.stamp_ns == t0 else
                            (car[1],) if f.stamp_ns == t0 + 3 * 10**9 else ()) for f in plain]
    acc.add_frames(late)
    assert acc.vehicle_crossings[ids["stop0"]] == []


def test_same_paint() -> None:
    from mapcheck.changes.geometry import same_paint

    a = np.array([[0.0, 0.0], [0.0, 3.5]])
    assert same_paint(a, a + [1.5, 0.0], 2.5, 12.0)  # parallel, 1.5 m beside, overlapping
    assert not same_paint(a, a + [3.0, 0.0], 2.5, 12.0)  # too far beside
    assert not same_paint(a, a + [0.0, 5.0], 2.5, 12.0)  # collinear but past its end: another lane's line
    assert not same_paint(a, np.array([[-1.75, 1.75], [1.75, 1.75]]), 2.5, 12.0)  # crossing, not parallel


def test_a_second_detection_beside_a_confirmed_line_is_not_new(scene: tuple[object, dict[str, int]]) -> None:
    hdmap, ids = scene
    lines = [hdmap.stop_lines[ids[f"stop{k}"]].xy_m for k in range(4)]  # type: ignore[attr-defined]
    beside = lines[0] + np.array([-1.5, 0.0])  # e.g. a zebra edge 1.5 m before the eastbound line
    acc = EvidenceAccumulator(hdmap, GridSpec())  # type: ignore[arg-type]
    acc.add_frames(_frames([*lines, beside], seed=8))
    findings = decide(acc)
    assert next(f for f in findings if f.stop_line_id == ids["stop0"]).finding == "confirmed"
    assert [f for f in findings if f.finding == "new"] == []


def test_fragments_and_crossing_markings_are_known_paint() -> None:
    from mapcheck.changes.geometry import meets_across, same_paint

    a = np.array([[0.0, 0.0], [0.0, 3.5]])
    piece = np.array([[0.1, 0.2], [-0.2, 1.1]])  # 1 m piece on the line, its orientation 18 degrees off
    assert same_paint(a, piece, 2.5, 12.0)
    lane_mark = np.array([[-1.4, 3.4], [-2.7, 3.4]])  # a lane marking ending 1.4 m before the line's end
    assert meets_across(a, lane_mark) and not same_paint(a, lane_mark, 2.5, 12.0)
    crossing_approach = np.array([[8.0, 8.0], [8.0 + 3.5, 8.0]])
    assert not meets_across(a, crossing_approach)


def test_a_rotated_cluster_centred_on_known_paint_is_that_paint() -> None:
    from mapcheck.changes.geometry import rotated_on, same_paint

    a = np.array([[0.0, 0.0], [0.0, 3.5]])
    mid = a.mean(axis=0)
    for deg, shift, expect in ((25.0, 0.5, True), (33.0, 1.2, True), (50.0, 0.0, False), (25.0, 2.5, False)):
        t = math.radians(deg)
        rot = np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])
        b = (a - mid) @ rot.T + mid + np.array([shift, 0.0])
        assert rotated_on(a, b, 1.5, 35.0) is expect, (deg, shift)
        assert not same_paint(a, b, 2.5, 12.0)  # the strict test alone would call it a new line
    neighbour = a + np.array([0.0, 3.6])  # the next lane's line, collinear: not centred on this one
    assert not rotated_on(a, neighbour, 1.5, 35.0)


def test_a_rotated_move_lands_on_the_true_centre() -> None:
    from mapcheck.changes.geometry import shifted_line

    true = np.array([[0.0, 0.0], [0.0, 3.5]])  # a line across an eastbound lane
    a = math.radians(6.0)
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    mid = true.mean(axis=0)
    stale = (true - mid) @ rot.T + mid + np.array([-4.5, 0.0])  # rotated 6 degrees, then 4.5 m back along the lane
    # what the detections show: the true line, seen from the stale line's frame
    u = (stale[1] - stale[0]) / np.linalg.norm(stale[1] - stale[0])
    n = np.array([-u[1], u[0]])
    smid = stale.mean(axis=0)
    # where the true line crosses the stale line's centre normal
    t = np.linalg.solve(np.column_stack([n, -(true[1] - true[0])]), true[0] - smid)[0]
    out, off = shifted_line(stale, t, -6.0)
    assert np.abs(out.mean(axis=0) - mid).max() < 0.02
    assert np.abs(out - true).max() < 0.05


def test_a_skewed_line_lands_where_whole_detections_put_it() -> None:
    from mapcheck.changes.geometry import shifted_line

    # an angled junction: the line is skewed 20 degrees to the eastbound lane's normal
    a = math.radians(20.0)
    true = np.array([[0.0, 0.0], [3.5 * math.sin(a), 3.5 * math.cos(a)]])
    stale = true + np.array([-4.0, 0.0])  # the map has it 4 m back along the lane (heading east)
    u = (stale[1] - stale[0]) / 3.5
    n = np.array([-u[1], u[0]])
    # the true line crosses the stale line's centre normal at this signed distance
    t = np.linalg.solve(np.column_stack([n, -(true[1] - true[0])]), true[0] - stale.mean(axis=0))[0]
    # whole-line detections put the paint's middle here (with noise across the line)
    out, off = shifted_line(stale, t, 0.0, centre_hint=true.mean(axis=0) + 0.05 * n)
    assert np.abs(out - true).max() < 1e-6 and off == pytest.approx((4.0, 0.0))
    out_no_hint, _ = shifted_line(stale, t, 0.0)  # without one: perpendicular, which slides a skewed line along
    assert np.abs(out_no_hint.mean(axis=0) - true.mean(axis=0)).max() > 0.5


def test_missing_needs_a_close_look(scene: tuple[object, dict[str, int]]) -> None:
    hdmap, ids = scene
    strong = DetectionRates(recall=(0.95,) * 5, precision=(0.95,) * 5)
    east = [f for f in _frames([], seed=9, passes=2) if f.map_T_ego.yaw_rad == 0.0]
    far = [f for f in east if f.map_T_ego.x_m <= -25.0]  # stop0 (x = -8) never closer than 17 m
    results = {}
    for name, frames in (("far", far), ("close", east)):
        acc = EvidenceAccumulator(hdmap, GridSpec())  # type: ignore[arg-type]
        acc.add_frames(frames)
        results[name] = next(f for f in decide(acc, strong) if f.stop_line_id == ids["stop0"])
    assert results["far"].finding == "unobserved" and "within 10 m" in results["far"].note
    assert results["close"].finding == "missing"


def test_worn_moved_line_with_traffic_is_moved(scene: tuple[object, dict[str, int]]) -> None:
    hdmap, ids = scene
    line0 = hdmap.stop_lines[ids["stop0"]].xy_m  # type: ignore[attr-defined]
    moved = line0 + np.array([-1.8, 0.0])  # 1.8 m back along the eastbound lane, worn: seen in 4 frames
    base = [f for f in _frames([], seed=10, passes=2) if f.map_T_ego.yaw_rad == 0.0]
    seen = {base[k].stamp_ns for k in (12, 20, 40, 50)}
    waiting = ((float(moved[:, 0].mean()) - 3.0, -1.75, 0.0),)
    results = {}
    for name, stopped in (("traffic", waiting), ("none", ())):
        frames = [
            FrameDetections(f.log, f.stamp_ns, f.map_T_ego,
                            (Segment(moved[0], moved[1], "map", 0.7),) if f.stamp_ns in seen else (), stopped)
            for f in base
        ]
        acc = EvidenceAccumulator(hdmap, GridSpec())  # type: ignore[arg-type]
        acc.add_frames(frames)
        results[name] = next(f for f in decide(acc) if f.stop_line_id == ids["stop0"])
    f = results["traffic"]
    assert f.finding == "moved" and f.offset_m == pytest.approx(1.8, abs=0.1) and "worn" in f.note
    assert results["none"].finding != "moved"
