from __future__ import annotations

import math
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mapcheck.detect.association import associate, pair_geometry
from mapcheck.detect.segments import Segment, segments_to_array
from mapcheck.errors import InputError
from mapcheck.geo import SE2


def seg(x0: float, y0: float, x1: float, y1: float, frame: str = "ego") -> Segment:
    return Segment([x0, y0], [x1, y1], frame=frame)


def rotated(s: Segment, deg: float) -> Segment:
    """``s`` rotated about its midpoint."""
    a = math.radians(deg)
    r = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    m = s.midpoint
    return Segment(m + r @ (s.p_start - m), m + r @ (s.p_end - m), frame=s.frame)


GT = seg(20.0, -5.0, 20.0, 5.0)  # 10 m line across the road, 20 m ahead


def test_exact_match() -> None:
    r = associate([GT], [seg(20.2, -4.0, 20.2, 4.0)])
    assert (r.n_pos, r.n_neg, r.n_gt, r.n_pred) == (1, 0, 1, 1)
    assert r.e_total_m == pytest.approx(0.2)
    assert r.mae_m == pytest.approx(0.2)
    (m,) = r.matches
    assert (m.gt_index, m.pred_index) == (0, 0)
    # GT runs along +y, so its left normal is -x: a prediction 0.2 m further ahead is at perp = -0.2
    assert m.perp_offset_m == pytest.approx(-0.2)
    assert m.along_offset_m == pytest.approx(0.0)
    assert m.overlap_m == pytest.approx(8.0)
    assert m.angle_deg == pytest.approx(0.0)


def test_duplicates_one_positive_one_negative() -> None:
    near, far = seg(20.1, -4.0, 20.1, 4.0), seg(20.4, -3.0, 20.4, 3.0)
    r = associate([GT], [far, near])
    assert (r.n_pos, r.n_neg) == (1, 1)
    assert r.matches[0].pred_index == 1  # the closer one
    assert r.unmatched_pred == (0,)
    assert r.e_total_m == pytest.approx(0.1)


def test_crossing_lines_do_not_match() -> None:
    crossing = seg(15.0, 0.0, 25.0, 0.0)  # perpendicular through the GT's middle: overlaps, angle 90
    r = associate([GT], [crossing])
    assert (r.n_pos, r.n_neg) == (0, 1)
    assert r.unmatched_gt == (0,)


def test_crossing_gt_lines_each_get_their_own_prediction() -> None:
    gts = [GT, seg(15.0, 0.0, 25.0, 0.0)]
    preds = [seg(14.9, 0.1, 24.9, 0.1), seg(20.05, -5.0, 20.05, 5.0)]
    r = associate(gts, preds)
    assert r.n_pos == 2 and r.n_neg == 0
    assert {(m.gt_index, m.pred_index) for m in r.matches} == {(0, 1), (1, 0)}
    assert r.e_total_m == pytest.approx(0.15)


@pytest.mark.parametrize(("deg", "matched"), [(7.9, True), (-7.9, True), (8.1, False), (-8.1, False)])
def test_angle_just_below_and_above_threshold(deg: float, matched: bool) -> None:
    r = associate([GT], [rotated(seg(20.0, -4.0, 20.0, 4.0), deg)], angle_thresh_deg=8.0)
    assert (r.n_pos == 1) is matched
    assert r.n_neg == (0 if matched else 1)


def test_angle_threshold_across_the_vertical_wrap() -> None:
    gt = seg(0.0, 0.0, 10.0, 0.0)  # orientation 0
    pred = seg(10.0, 0.3, 0.0, 0.3 + 10.0 * math.tan(math.radians(3.0)))  # orientation ~177 deg, 3 deg off
    r = associate([gt], [pred])
    assert r.n_pos == 1
    assert r.matches[0].angle_deg == pytest.approx(3.0)


def test_no_overlap_no_match() -> None:
    beside = seg(20.0, 6.0, 20.0, 12.0)  # collinear but entirely beyond the GT's end
    r = associate([GT], [beside])
    assert (r.n_pos, r.n_neg) == (0, 1)
    # a margin lets a prediction ending 0.5 m beyond the GT's end count as overlapping
    r2 = associate([GT], [seg(20.0, 5.5, 20.0, 12.0)], margin_m=1.0)
    assert r2.n_pos == 1


def test_touching_interval_counts_as_overlap() -> None:
    r = associate([GT], [seg(20.0, 5.0, 20.0, 9.0)])
    assert r.n_pos == 1
    assert r.matches[0].overlap_m == pytest.approx(0.0)


def test_max_dist_limits_candidates() -> None:
    pred = seg(23.0, -4.0, 23.0, 4.0)
    assert associate([GT], [pred]).n_pos == 1  # evaluation: any distance
    assert associate([GT], [pred], max_dist_m=2.0).n_pos == 0


def test_greedy_in_gt_order_as_in_the_paper() -> None:
    # GT 0 takes the only prediction even though GT 1 is closer to it: Algorithm 1 is greedy in GT order
    gts = [seg(20.0, -5.0, 20.0, 5.0), seg(20.4, -5.0, 20.4, 5.0)]
    pred = [seg(20.3, -4.0, 20.3, 4.0)]
    r = associate(gts, pred)
    assert r.matches[0].gt_index == 0 and r.unmatched_gt == (1,)
    r2 = associate(gts[::-1], pred)
    assert r2.matches[0].gt_index == 0 and r2.matches[0].distance_m == pytest.approx(0.1)


def test_tie_goes_to_lowest_prediction_index() -> None:
    a, b = seg(20.3, -4.0, 20.3, 4.0), seg(19.7, -4.0, 19.7, 4.0)
    assert associate([GT], [a, b]).matches[0].pred_index == 0
    assert associate([GT], [b, a]).matches[0].pred_index == 0


def test_distance_is_mean_perpendicular_distance_of_prediction_points() -> None:
    tilted = seg(20.0, -4.0, 20.0 + 8.0 * math.tan(math.radians(5.0)), 4.0)  # 0 at one end, 0.7 at the other
    r = associate([GT], [tilted])
    expected = 0.5 * 8.0 * math.tan(math.radians(5.0))
    assert r.matches[0].distance_m == pytest.approx(expected)
    # the literal dist(l_g, l_p): GT points to the prediction's line, longer GT -> larger mean distance
    r_gt = associate([GT], [tilted], distance_from="gt")
    y = np.linspace(-5.0, 5.0, 10)  # the GT's 10 points; the prediction's line crosses x = 20 at y = -4
    assert r_gt.matches[0].distance_m == pytest.approx(np.mean(np.abs(y + 4.0)) * math.sin(math.radians(5.0)))
    with pytest.raises(InputError):
        associate([GT], [tilted], distance_from="both")  # type: ignore[arg-type]


def test_empty_inputs() -> None:
    r = associate([], [])
    assert (r.n_pos, r.n_neg, r.e_total_m, r.mae_m) == (0, 0, 0.0, None)
    r = associate([GT], [])
    assert r.unmatched_gt == (0,) and r.n_neg == 0
    r = associate([], [GT])
    assert r.n_neg == 1 and r.unmatched_pred == (0,)


def test_frames_must_agree() -> None:
    with pytest.raises(InputError):
        associate([GT], [seg(20.0, -4.0, 20.0, 4.0, frame="map")])
    with pytest.raises(InputError):
        associate([GT, seg(0, 0, 1, 0, frame="map")], [])


def test_array_inputs_match_segment_inputs() -> None:
    gts = [GT, seg(0.0, 0.0, 5.0, 0.0)]
    preds = [seg(0.1, 0.1, 5.1, 0.1), seg(20.1, -4.0, 20.1, 4.0)]
    a = associate(gts, preds)
    b = associate(segments_to_array(gts), segments_to_array(preds))
    assert a == b
    with pytest.raises(InputError):
        associate(np.zeros((3, 2)), np.zeros((0, 2, 2)))


def _random_lines(rng: np.random.Generator, n: int) -> np.ndarray:
    c = rng.uniform(-500.0, 500.0, size=(n, 2))
    a = rng.uniform(0.0, np.pi, size=n)
    half = rng.uniform(1.5, 6.0, size=n)[:, None]
    u = np.column_stack([np.cos(a), np.sin(a)])
    return np.stack([c - half * u, c + half * u], axis=1)


def _reference(gt: np.ndarray, pred: np.ndarray, thresh: float) -> tuple[int, int, float, list[tuple[int, int]]]:
    """Algorithm 1 line by line with Python loops over pairs (slow, for cross-checking)."""
    geo = pair_geometry(gt, pred)
    alive = list(range(len(pred)))
    n_pos, e, pairs = 0, 0.0, []
    for i in range(len(gt)):
        d_min, idx = math.inf, -1
        for j in alive:
            overlaps = geo.t_hi[i, j] >= 0 and geo.t_lo[i, j] <= geo.gt_length[i]
            if overlaps and geo.distance_m[i, j] < d_min and geo.angle_deg[i, j] < thresh:
                d_min, idx = float(geo.distance_m[i, j]), j
        if idx != -1:
            n_pos, e = n_pos + 1, e + d_min
            alive.remove(idx)
            pairs.append((i, idx))
    return n_pos, len(alive), e, pairs


def test_vectorized_equals_reference_loop() -> None:
    rng = np.random.default_rng(7)
    gt = _random_lines(rng, 120) * 0.1  # dense: many overlaps
    pred = gt + rng.normal(0.0, 0.15, size=gt.shape)
    pred = np.concatenate([pred, _random_lines(rng, 60) * 0.1])
    r = associate(gt, pred)
    n_pos, n_neg, e, pairs = _reference(gt, pred, 8.0)
    assert (r.n_pos, r.n_neg) == (n_pos, n_neg)
    assert r.e_total_m == pytest.approx(e)
    assert [(m.gt_index, m.pred_index) for m in r.matches] == pairs
    assert r.n_pos > 60


def test_chunking_gives_the_same_result(monkeypatch: pytest.MonkeyPatch) -> None:
    import mapcheck.detect.association as mod

    rng = np.random.default_rng(3)
    gt = _random_lines(rng, 80) * 0.05
    pred = gt[::-1] + rng.normal(0.0, 0.1, size=gt.shape)
    full = associate(gt, pred)
    monkeypatch.setattr(mod, "_CHUNK_PAIRS", 7 * len(pred))
    assert associate(gt, pred) == full


def test_deterministic() -> None:
    rng = np.random.default_rng(11)
    gt = _random_lines(rng, 200) * 0.2
    pred = gt + rng.normal(0.0, 0.2, size=gt.shape)
    assert associate(gt, pred) == associate(gt.copy(), pred.copy())


def test_thousand_by_thousand_under_a_second() -> None:
    rng = np.random.default_rng(0)
    gt = _random_lines(rng, 1000)
    pred = gt + rng.normal(0.0, 0.2, size=gt.shape)
    associate(gt[:10], pred[:10])
    t0 = time.perf_counter()
    r = associate(gt, pred)
    dt = time.perf_counter() - t0
    assert r.n_pos > 900
    assert dt < 2.0, f"1000 x 1000 association took {dt:.2f} s"  # target < 1 s; slack for a loaded 2-core CI box


@settings(max_examples=25, deadline=None, derandomize=True)
@given(
    seed=st.integers(0, 10_000),
    x=st.floats(-1e4, 1e4),
    y=st.floats(-1e4, 1e4),
    yaw=st.floats(-math.pi, math.pi),
)
def test_invariant_under_rigid_motion_and_endpoint_order(seed: int, x: float, y: float, yaw: float) -> None:
    rng = np.random.default_rng(seed)
    gt = _random_lines(rng, 40) * 0.05
    pred = np.concatenate(
        [gt[rng.permutation(40)[:30]] + rng.normal(0, 0.2, (30, 2, 2)), _random_lines(rng, 10) * 0.05]
    )
    base = associate(gt, pred)
    t = SE2(x, y, yaw)
    moved = associate(t.apply(gt), t.apply(pred))
    assert [(m.gt_index, m.pred_index) for m in moved.matches] == [(m.gt_index, m.pred_index) for m in base.matches]
    np.testing.assert_allclose([m.distance_m for m in moved.matches], [m.distance_m for m in base.matches], atol=1e-6)
    flipped = associate(gt, pred[:, ::-1])  # prediction direction must not matter
    assert [(m.gt_index, m.pred_index) for m in flipped.matches] == [(m.gt_index, m.pred_index) for m in base.matches]
    np.testing.assert_allclose([m.distance_m for m in flipped.matches], [m.distance_m for m in base.matches])
    rev = associate(gt[:, ::-1], pred)  # GT direction flips only the sign of the offsets
    assert [(m.gt_index, m.pred_index) for m in rev.matches] == [(m.gt_index, m.pred_index) for m in base.matches]
    np.testing.assert_allclose([m.perp_offset_m for m in rev.matches], [-m.perp_offset_m for m in base.matches])
    np.testing.assert_allclose([m.along_offset_m for m in rev.matches], [-m.along_offset_m for m in base.matches])
