"""Painted lines: grouping of per-lane and stacked map lines, the painted-line evaluation, and validate's evidence."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mapcheck.changes import DetectionRates, EvidenceAccumulator, FrameDetections, decide
from mapcheck.detect.association import associate
from mapcheck.detect.painted import group_line, painted_groups, relation, shared_matches
from mapcheck.detect.segments import Segment
from mapcheck.evaluation.logs import Evaluation, MapTruth, add_frame
from mapcheck.evaluation.metrics import RangeBinnedMetrics
from mapcheck.evaluation.painted import line_visibility, painted_lines
from mapcheck.geo import SE2, MapFrame
from mapcheck.grid.spec import GridSpec
from mapcheck.hdmap.model import HDMap, StopLine
from mapcheck.sim.world import StopLineTruth, TrafficDemand, World, world_json_text

LANE_M = 3.5


def lanes(x: float, n: int = 3, dy: float = 0.0) -> list[np.ndarray]:
    """``n`` per-lane stop lines across the road at ``x`` (along y), touching end to end."""
    return [np.array([[x, k * LANE_M + dy], [x, (k + 1) * LANE_M + dy]]) for k in range(n)]


def hd_map(lines: list[np.ndarray], source: str = "m.osm") -> HDMap:
    """A map of bare stop lines, ids 10, 11, ..."""
    stop_lines = {10 + k: StopLine(10 + k, xy) for k, xy in enumerate(lines)}
    return HDMap(source, MapFrame.local(), stop_lines, {}, {}, {})


def test_touching_collinear_lines_are_one_painted_line() -> None:
    segs = np.array(lanes(20.0) + [np.array([[20.05, 10.6], [20.1, 14.0]])])  # a fourth, slightly off and tilted
    g = painted_groups(segs)
    assert g.members == ((0, 1, 2, 3),)
    assert g.twins == ((), (), (), ())
    assert relation(segs[0], segs[1]).collinear and not relation(segs[0], segs[1]).stacked
    line = group_line(segs, g.members[0])
    assert line[0] == pytest.approx([20.03, 0.0], abs=0.05)
    assert line[1] == pytest.approx([20.03, 14.0], abs=0.05)


def test_stacked_parallel_lines_are_one_painted_line_of_twins() -> None:
    segs = np.array([[[20.0, 0.0], [20.0, 3.5]], [[21.0, 0.2], [21.0, 3.4]], [[40.0, 0.0], [40.0, 3.5]]])
    g = painted_groups(segs)
    assert g.members == ((0, 1), (2,))
    assert g.twins == ((1,), (0,), ())
    assert np.allclose(group_line(segs, (0, 1)), [[20.5, 0.0], [20.5, 3.5]], atol=0.05)


@pytest.mark.parametrize(
    "b",
    [
        [[20.0, 3.5], [23.5, 3.5]],  # perpendicular, touching
        [[20.0, 8.5], [20.0, 12.0]],  # collinear but 5 m beyond the end
        [[23.0, 0.0], [23.0, 3.5]],  # parallel, 3 m apart (the next line of the approach)
        [[20.7, 3.5], [20.7, 7.0]],  # touching end to end but 0.7 m back (a lane's line that moved)
        [[20.0, 3.5], [21.0, 6.8]],  # touching, turned by 17 degrees
    ],
)
def test_perpendicular_far_or_offset_lines_stay_apart(b: list[list[float]]) -> None:
    segs = np.array([[[20.0, 0.0], [20.0, 3.5]], b])
    assert painted_groups(segs).members == ((0,), (1,))


def test_stacks_do_not_chain_into_a_block() -> None:
    segs = np.array([[[20.0 + 1.2 * k, 0.0], [20.0 + 1.2 * k, 3.5]] for k in range(4)])  # 1.2 m apart, 3.6 m deep
    g = painted_groups(segs)
    assert all(len(m) <= 2 for m in g.members)
    assert sorted(k for m in g.members for k in m) == [0, 1, 2, 3]


def test_painted_lines_of_a_map() -> None:
    hd = hd_map(lanes(20.0) + [np.array([[40.0, 0.0], [40.0, 7.0]])])
    out = painted_lines(hd)
    assert [p.members for p in out] == [(10, 11, 12), (13,)]
    assert out[0].id == 10
    assert np.allclose(out[0].xy_m, [[20.0, 0.0], [20.0, 10.5]])


def test_a_long_detection_over_three_lanes_is_recall_one_painted_one_third_one_to_one() -> None:
    truth = MapTruth.of(hd_map(lanes(20.0, dy=-5.25)))
    ev = Evaluation()
    pred = [Segment([20.05, -5.25], [20.05, 5.25], frame="ego")]
    for _ in range(4):  # a standing car: four views of the same lines
        add_frame(ev, truth, SE2(0.0, 0.0, 0.0), GridSpec(), pred, 8.0, 2.0)
    painted, one = ev.painted.bins()[2], ev.one_to_one.bins()[2]  # 20-30 m
    assert (painted.recall, painted.precision, painted.n_gt, painted.n_lines) == (1.0, 1.0, 4, 1)
    assert one.recall == pytest.approx(1 / 3) and one.precision == 1.0
    assert (one.n_gt, one.n_lines) == (12, 3)
    doc = ev.to_json(model="m")
    assert doc["bins"] == doc["protocols"]["one_to_one"]["bins"]  # top level: the paper's protocol
    assert doc["headline"] == "painted" and doc["protocols"]["painted"]["bins"][2]["recall"] == 1.0
    assert doc["protocols"]["painted"]["bins"][2]["n_lines"] == 1 and "painted_faint" not in doc["protocols"]
    assert json.loads(json.dumps(doc)) == doc
    table = ev.format_table("x").splitlines()
    assert table[3].startswith("x painted") and table[4].startswith("x one-to-one")
    assert "views" in table[7] and "lines" in table[7]
    counts = table[10].replace("|", " ").split()  # one-to-one views and lines per bin
    assert counts[:3] == ["x", "one-to-one", "0"] and counts[6:9] == ["12", "3", "0"]


def test_faint_lines_are_scored_apart_when_the_world_truth_is_beside_the_map(tmp_path: Path) -> None:
    lines = [np.array([[20.0, -2.0], [20.0, 2.0]]), np.array([[30.0, -2.0], [30.0, 2.0]])]
    vis = [0.9, 0.1]
    pairs = enumerate(zip(lines, vis, strict=True))
    truth = [StopLineTruth(10 + k, xy, v, 0.4, 1, (), "traffic_sign") for k, (xy, v) in pairs]
    world = World(
        0, "grid", 49.0, 8.4, (0.0, 0.0, 50.0, 50.0), [], [], truth, [], np.zeros((0, 6)), np.zeros((0, 4)),
        np.zeros((0, 3)), np.zeros((0, 5)), TrafficDemand(0, 0), [],
    )
    (tmp_path / "world.json").write_text(world_json_text(world))
    hd = hd_map(lines, source=str(tmp_path / "map.osm"))
    assert line_visibility(hd) == {10: 0.9, 11: 0.1}
    assert line_visibility(hd_map(lines, source=str(tmp_path / "other" / "map.osm"))) is None
    ev = Evaluation()
    pred = [Segment([20.1, -2.0], [20.1, 2.0], frame="ego"), Segment([25.0, 10.0], [25.0, 12.0], frame="ego")]
    add_frame(ev, MapTruth.of(hd), SE2(0.0, 0.0, 0.0), GridSpec(), pred, 8.0, 2.0)
    assert ev.painted_clear is not None and ev.painted_faint is not None
    clear, faint = ev.painted_clear.bins()[2], ev.painted_faint.bins()[3]
    assert (clear.recall, clear.precision, clear.n_gt, clear.n_pred) == (1.0, 0.5, 1, 2)  # the false alarm counts
    assert (faint.recall, faint.n_gt, faint.n_pred) == (0.0, 1, 0)  # ... but not against faint paint
    doc = ev.to_json()["protocols"]
    assert doc["painted_faint"]["bins"][3]["precision"] is None and doc["painted_clear"]["min_visibility"] == 0.3
    assert [r for r in ev.rows("o")] == ["o painted", "o one-to-one", "o painted clear", "o painted faint"]


def test_line_ids_merge_and_round_trip() -> None:
    a, b = RangeBinnedMetrics(), RangeBinnedMetrics()
    seg = [Segment([5.0, -2.0], [5.0, 2.0], frame="ego")]
    a.add_frame(seg, seg, gt_ids=["m#1"])
    b.add_frame(seg, [], gt_ids=["m#1"])
    b.add_frame(seg, [], gt_ids=["m#2"])
    m = a.merge(b)
    assert (m.bins()[0].n_gt, m.bins()[0].n_lines) == (3, 2)
    back = RangeBinnedMetrics.from_counts(json.loads(json.dumps(m.counts())))
    assert back.counts() == m.counts() and back.to_json() == m.to_json()
    assert "n_lines" not in RangeBinnedMetrics().to_json()["bins"][0]  # untracked: the old shape


def test_a_detection_covering_two_of_three_lanes_shares_with_the_second_only() -> None:
    gt = np.array(lanes(20.0))
    det = np.array([[[20.1, 0.0], [20.1, 7.2]]])
    res = associate(gt, det, 15.0, margin_m=1.0, max_dist_m=6.0)
    shared = shared_matches(gt, det, res, painted_groups(gt).label, 15.0, 6.0)
    assert [m.gt_index for m in res.matches] == [0] and sorted(shared) == [1]
    assert shared[1].via_index == 0 and shared[1].match.perp_offset_m == pytest.approx(-0.1)
    assert np.allclose(shared[1].piece, [[20.1, 3.5], [20.1, 7.0]])


def _approach(lines: list[np.ndarray], paint: list[np.ndarray], log: str = "a") -> list[FrameDetections]:
    """The ego drives along +x towards lines at x = 20 (from 45 m away to 3 m); ``paint`` detected every frame."""
    out = []
    for k in range(22):
        x = -25.0 + 2.0 * k
        dets = tuple(Segment(p[0], p[1], frame="map", score=0.9) for p in paint)
        out.append(FrameDetections(log, k * 10**9, SE2(x, 5.25, 0.0), dets))
    return out


def test_validate_confirms_every_per_lane_line_a_detection_covers() -> None:
    lines = lanes(20.0)
    acc = EvidenceAccumulator(hd_map(lines), GridSpec())
    acc.add_frames(_approach(lines, [np.array([[20.05, -0.1], [20.05, 10.6]])]))
    by_id = {f.stop_line_id: f for f in decide(acc, DetectionRates())}
    assert {sid: f.finding for sid, f in by_id.items()} == {10: "confirmed", 11: "confirmed", 12: "confirmed"}
    assert all(f.note == "" for f in by_id.values())
    via = {sid: {o.via_line_id for o in obs} for sid, obs in acc.observations.items()}
    assert sum(v == {None} for v in via.values()) == 1  # one line matched itself; the others shared its detection


def test_validate_a_lane_without_paint_is_still_missing() -> None:
    lines = lanes(20.0)
    acc = EvidenceAccumulator(hd_map(lines), GridSpec())
    acc.add_frames(_approach(lines, [np.array([[20.05, 0.0], [20.05, 7.0]])]))  # the third lane has no paint
    by_id = {f.stop_line_id: f.finding for f in decide(acc)}
    assert by_id == {10: "confirmed", 11: "confirmed", 12: "missing"}


def test_validate_stacked_twins_are_both_here_when_the_paint_is_on_either() -> None:
    lines = [np.array([[20.0, 0.0], [20.0, 10.5]]), np.array([[21.0, 0.0], [21.0, 10.5]])]
    for paint_x, moved in ((20.0, False), (21.0, False), (23.0, True)):
        acc = EvidenceAccumulator(hd_map(lines), GridSpec())
        acc.add_frames(_approach(lines, [np.array([[paint_x, 0.0], [paint_x, 10.5]])]))
        by_id = {f.stop_line_id: f for f in decide(acc)}
        assert "also stop line 11" in by_id[10].note and "also stop line 10" in by_id[11].note
        if not moved:
            assert [by_id[s].finding for s in (10, 11)] == ["confirmed", "confirmed"]
        else:  # the painted line moved 2 m beyond the nearer twin: both move onto it, each by its own offset
            assert [by_id[s].finding for s in (10, 11)] == ["moved", "moved"]
            assert [round(by_id[s].offset_m, 1) for s in (10, 11)] == [3.0, 2.0]
            for s in (10, 11):
                xy = by_id[s].observed_xy_m
                assert xy is not None and np.allclose(xy[:, 0], 23.0, atol=0.05)
        assert not [f for f in by_id.values() if f.finding == "missing"]
