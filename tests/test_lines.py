from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mapcheck.detect.segments import (
    Segment,
    angle_between_deg,
    extract_segments,
    extract_segments_grid,
    mask_to_segments,
    mean_perp_distance,
    merge_segments,
    segments_to_array,
    threshold_map,
)
from mapcheck.errors import InputError
from mapcheck.geo import SE2
from mapcheck.grid.spec import GridSpec

SPEC = GridSpec()


def exact_mask(spec: GridSpec, p0: np.ndarray, p1: np.ndarray, width_m: float) -> np.ndarray:
    """Cells whose centre lies within width/2 of the segment (ego frame): an exact raster, no cv2 rounding."""
    c = spec.cell_centers_ego().reshape(-1, 2)
    d = p1 - p0
    t = np.clip((c - p0) @ d / (d @ d), 0.0, 1.0)
    dist = np.linalg.norm(c - (p0 + t[:, None] * d), axis=1)
    return (dist <= width_m / 2).reshape(spec.shape)


def line(angle_deg: float, centre: tuple[float, float], length_m: float) -> tuple[np.ndarray, np.ndarray]:
    a = math.radians(angle_deg)
    u = np.array([math.cos(a), math.sin(a)])
    c = np.asarray(centre, dtype=float)
    return c - 0.5 * length_m * u, c + 0.5 * length_m * u


def endpoint_error(seg: Segment, p0: np.ndarray, p1: np.ndarray) -> float:
    a = max(np.linalg.norm(seg.p_start - p0), np.linalg.norm(seg.p_end - p1))
    b = max(np.linalg.norm(seg.p_start - p1), np.linalg.norm(seg.p_end - p0))
    return float(min(a, b))


def ang_diff(a_deg: float, b_deg: float) -> float:
    d = abs(a_deg - b_deg) % 180.0
    return min(d, 180.0 - d)


# ---------------------------------------------------------------- Segment


def test_segment_properties_vertical_and_horizontal() -> None:
    s = Segment([0.0, 0.0], [0.0, 5.0])
    assert s.length_m == pytest.approx(5.0)
    assert s.orientation_rad == pytest.approx(math.pi / 2)
    np.testing.assert_allclose(s.direction, [0.0, 1.0])
    np.testing.assert_allclose(s.midpoint, [0.0, 2.5])
    # reversed direction gives the same undirected orientation, never pi
    assert Segment([3.0, 0.0], [0.0, 0.0]).orientation_rad == 0.0
    assert Segment([0.0, 5.0], [0.0, 0.0]).orientation_rad == pytest.approx(math.pi / 2)
    assert s.as_array().shape == (2, 2)


def test_segment_validation_and_equality() -> None:
    with pytest.raises(InputError):
        Segment([0.0, np.nan], [1.0, 1.0])
    with pytest.raises(InputError):
        Segment([0.0, 0.0, 0.0], [1.0, 1.0])
    a = Segment([0.0, 0.0], [1.0, 1.0], score=0.5)
    assert a == Segment(np.array([0.0, 0.0]), (1.0, 1.0), score=0.5)
    assert a != Segment([0.0, 0.0], [1.0, 1.0], score=0.6)
    assert len({a, Segment([0.0, 0.0], [1.0, 1.0], score=0.5)}) == 1
    with pytest.raises(ValueError):
        a.p_start[0] = 3.0  # endpoints are read-only


def test_transformed_se2_roundtrip() -> None:
    s = Segment([1.0, 2.0], [4.0, 6.0], frame="ego", score=0.7, n_pixels=9)
    map_T_ego = SE2(100.0, -50.0, 0.7)
    m = s.transformed(map_T_ego, "map")
    assert m.frame == "map" and m.score == 0.7 and m.n_pixels == 9
    assert m.length_m == pytest.approx(s.length_m)
    assert (m.orientation_rad - s.orientation_rad) % math.pi == pytest.approx(0.7)
    back = m.transformed(map_T_ego.inverse(), "ego")
    np.testing.assert_allclose(back.as_array(), s.as_array(), atol=1e-9)


def test_from_polyline_uses_chord() -> None:
    s = Segment.from_polyline(np.array([[0.0, 0.0], [1.0, 0.1], [2.0, 0.0]]))
    np.testing.assert_allclose(s.as_array(), [[0, 0], [2, 0]])
    assert s.frame == "map"


# ---------------------------------------------------------------- extraction


@settings(max_examples=40, deadline=None, derandomize=True)
@given(
    angle=st.floats(0.0, 180.0),
    cx=st.floats(-10.0, 45.0),
    cy=st.floats(-20.0, 20.0),
    length=st.floats(5.0, 12.0),
    width=st.sampled_from([0.3, 0.45, 0.6]),
)
def test_pca_recovers_line_on_exact_raster(angle: float, cx: float, cy: float, length: float, width: float) -> None:
    p0, p1 = line(angle, (cx, cy), length)
    segs = extract_segments(exact_mask(SPEC, p0, p1, width), SPEC)
    assert len(segs) == 1
    s = segs[0]
    assert s.frame == "ego"
    # a line about one cell wide is a staircase: its axis is known to about one cell over its length
    tol_deg = max(2.0, 1.2 * math.degrees(math.atan(SPEC.resolution_m / length)))
    assert ang_diff(math.degrees(s.orientation_rad), angle) < tol_deg
    assert endpoint_error(s, p0, p1) < 1.5 * SPEC.resolution_m
    assert 0.0 <= s.orientation_rad < math.pi


def test_short_thin_line_angle_is_limited_by_the_raster() -> None:
    # a 3 m line one cell wide: the staircase bounds the PCA angle to a few degrees (docs/evaluation.md)
    for angle in (1.0, 17.0, 44.0, 91.0, 133.0):
        p0, p1 = line(angle, (12.0, 5.0), 3.0)
        (s,) = extract_segments(exact_mask(SPEC, p0, p1, 0.3), SPEC)
        assert ang_diff(math.degrees(s.orientation_rad), angle) < 4.0
        assert endpoint_error(s, p0, p1) < 1.5 * SPEC.resolution_m


@pytest.mark.parametrize("angle", list(range(0, 181, 15)))
def test_pca_on_gridspec_rasterize_lines(angle: int) -> None:
    p0, p1 = line(angle, (18.0, -4.0), 8.0)
    mask = SPEC.rasterize_lines([np.stack([p0, p1])], width_m=0.5)
    segs = extract_segments(mask, SPEC)
    assert len(segs) == 1
    s = segs[0]
    assert ang_diff(math.degrees(s.orientation_rad), angle) < 2.0
    assert endpoint_error(s, p0, p1) < 2 * SPEC.resolution_m
    assert s.length_m == pytest.approx(8.0, abs=2 * SPEC.resolution_m + 0.5)  # cv2 draws round caps


def test_score_is_mean_probability_and_threshold() -> None:
    prob = np.zeros(SPEC.shape)
    prob[100, 50:70] = 0.9
    prob[100, 70:80] = 0.6
    prob[200, 10:30] = 0.4  # below threshold
    segs = extract_segments(prob, SPEC, threshold=0.5)
    assert len(segs) == 1
    assert segs[0].score == pytest.approx((20 * 0.9 + 10 * 0.6) / 30)
    assert segs[0].n_pixels == 30
    assert len(extract_segments(prob, SPEC, threshold=0.3)) == 2


def test_threshold_map_by_range() -> None:
    tmap = threshold_map(SPEC, [5.0, 45.0], [0.9, 0.5])
    assert tmap.shape == SPEC.shape
    xy = SPEC.cell_centers_ego()
    dist = np.hypot(xy[..., 0], xy[..., 1])
    assert np.allclose(tmap[dist <= 5.0], 0.9)
    assert np.allclose(tmap[dist >= 45.0], 0.5)
    mid = (dist > 24.9) & (dist < 25.1)
    assert np.allclose(tmap[mid], 0.7, atol=0.01)
    # a faint far line (p = 0.6) passes the per-range threshold but not the near one; a near one does not
    prob = np.zeros(SPEC.shape)
    rc_far = SPEC.ego_to_cell(np.array([[47.0, -3.0], [47.0, 3.0]]))
    rc_near = SPEC.ego_to_cell(np.array([[3.0, -3.0], [3.0, 3.0]]))
    for rc in (rc_far, rc_near):
        r = int(rc[0, 0])
        c0, c1 = sorted(int(v) for v in rc[:, 1])
        prob[r, c0:c1] = 0.6
    segs = extract_segments(prob, SPEC, threshold=tmap)
    assert len(segs) == 1 and segs[0].midpoint[0] == pytest.approx(47.0, abs=0.3)
    assert len(extract_segments(prob, SPEC, threshold=0.9)) == 0
    with pytest.raises(InputError, match="increasing"):
        threshold_map(SPEC, [45.0, 5.0], [0.5, 0.9])


def test_grid_frame_segments_and_filters() -> None:
    mask = np.zeros((64, 64), dtype=bool)
    mask[10, 5:25] = True  # horizontal in the image: along columns
    mask[30:50, 40] = True  # vertical in the image
    mask[60, 60] = True  # one cell: dropped by min_pixels
    segs = extract_segments_grid(mask, min_pixels=3)
    assert len(segs) == 2
    a, b = segs
    assert a.frame == "grid"
    np.testing.assert_allclose(sorted([a.p_start[1], a.p_end[1]]), [5.5, 24.5])
    np.testing.assert_allclose([a.p_start[0], a.p_end[0]], [10.5, 10.5])
    assert a.length_m == pytest.approx(19.0)
    np.testing.assert_allclose([b.p_start[1], b.p_end[1]], [40.5, 40.5])
    assert len(extract_segments_grid(mask, min_pixels=1)) == 3
    assert len(extract_segments_grid(mask, min_length_cells=19.5)) == 0


def test_eight_connectivity_joins_diagonal_cells() -> None:
    mask = np.eye(20, dtype=bool)
    assert len(extract_segments_grid(mask)) == 1


def test_extract_rejects_wrong_shape() -> None:
    with pytest.raises(InputError):
        extract_segments(np.zeros((10, 10)), SPEC)
    with pytest.raises(InputError):
        extract_segments_grid(np.zeros((2, 3, 4)))
    assert extract_segments(np.zeros(SPEC.shape), SPEC) == []


# ---------------------------------------------------------------- distance / angle


def test_mean_perp_distance_exact_and_crossing() -> None:
    a = np.array([[[0.0, 1.0], [10.0, 1.0]], [[0.0, -1.0], [10.0, 1.0]]])
    b = np.array([[[0.0, 0.0], [1.0, 0.0]]])  # the x axis
    d = mean_perp_distance(a, b, n_interp=10)
    assert d[0, 0] == pytest.approx(1.0)
    t = np.linspace(0, 1, 10)
    assert d[1, 0] == pytest.approx(np.abs(-1 + 2 * t).mean())  # crossing: the n points themselves
    with pytest.raises(InputError):
        mean_perp_distance(a, b, n_interp=1)


def test_angle_uses_orientation_not_slope() -> None:
    th = np.array([math.radians(89.0), math.radians(91.0), 0.0, math.radians(179.5)])
    ang = angle_between_deg(th, th)
    assert ang[0, 1] == pytest.approx(2.0)  # across vertical, where slopes blow up
    assert ang[2, 3] == pytest.approx(0.5)  # across the 0/180 wrap
    assert ang[0, 2] == pytest.approx(89.0)


# ---------------------------------------------------------------- merging


def test_broken_collinear_fragments_merge() -> None:
    segs = [
        Segment([20.0, -6.0], [20.0, -2.5]),
        Segment([20.05, -1.5], [20.05, 3.0]),
        Segment([19.95, 3.8], [19.95, 6.0]),
    ]
    out = merge_segments(segs)
    assert len(out) == 1
    m = out[0]
    assert m.length_m == pytest.approx(12.0, abs=0.05)
    assert abs(m.midpoint[0] - 20.0) < 0.06
    assert ang_diff(math.degrees(m.orientation_rad), 90.0) < 1.0


def test_close_parallel_lines_do_not_merge() -> None:
    segs = [Segment([20.0, -4.0], [20.0, 4.0]), Segment([20.5, -4.0], [20.5, 4.0])]
    assert len(merge_segments(segs)) == 2


def test_fragments_at_large_angle_do_not_merge() -> None:
    a = Segment([0.0, 0.0], [5.0, 0.0])
    b = Segment([5.0, 0.0], [10.0, 10.0 * math.tan(math.radians(9.0)) / 2])  # 9 deg, touching
    assert len(merge_segments([a, b])) == 2
    c = Segment([5.0, 0.0], [10.0, 5.0 * math.tan(math.radians(5.0))])  # 5 deg, touching
    assert len(merge_segments([a, c])) == 1


def test_max_gap_limits_merging() -> None:
    segs = [Segment([0.0, 0.0], [3.0, 0.0]), Segment([8.0, 0.0], [11.0, 0.0])]  # 5 m apart on one line
    assert len(merge_segments(segs)) == 2  # default: gaps up to 3 m
    assert len(merge_segments(segs, max_gap_m=math.inf)) == 1  # the paper: no gap limit
    assert len(merge_segments(segs, max_gap_m=5.0)) == 1


def test_noise_blobs_do_not_chain_into_long_lines() -> None:
    mask = np.zeros(SPEC.shape, dtype=bool)
    for c in range(10, 250, 20):  # 2x4 blobs (0.8 m long) 20 cells (5.2 m) apart along one row
        mask[100:102, c : c + 4] = True
    assert mask_to_segments(mask, SPEC) == []  # each blob is shorter than min_length_m
    chained = merge_segments(extract_segments(mask, SPEC), max_gap_m=math.inf)
    assert len(chained) == 1 and chained[0].length_m > 55.0  # what the paper's unbounded merge does


def test_merge_is_deterministic_and_order_stable() -> None:
    rng = np.random.default_rng(0)
    segs = []
    for k in range(6):  # six fragments of 3 true lines, shuffled
        x = 10.0 + 5.0 * (k % 3)
        y0 = -6.0 + 6.0 * (k // 3) + rng.uniform(0, 0.3)
        segs.append(Segment([x + rng.normal(0, 0.03), y0], [x + rng.normal(0, 0.03), y0 + 4.5], score=0.8, n_pixels=20))
    order = rng.permutation(len(segs))
    a = merge_segments(segs)
    b = merge_segments(segs)
    assert a == b
    assert len(a) == 3
    c = merge_segments([segs[i] for i in order])
    assert sorted(round(s.midpoint[0], 6) for s in a) == sorted(round(s.midpoint[0], 6) for s in c)
    assert all(s.n_pixels == 40 for s in a)


def test_merge_rejects_mixed_frames() -> None:
    with pytest.raises(InputError):
        merge_segments([Segment([0, 0], [1, 0], frame="ego"), Segment([0, 0], [1, 0], frame="map")])


def test_mask_to_segments_joins_a_broken_mask_line() -> None:
    p0, p1 = line(90.0, (25.0, 0.0), 10.0)
    mask = exact_mask(SPEC, p0, p1, 0.45)
    cut = exact_mask(SPEC, *line(0.0, (25.0, 1.0), 3.0), 0.8)  # erase a 0.8 m gap
    mask &= ~cut
    assert len(extract_segments(mask, SPEC)) == 2
    out = mask_to_segments(mask, SPEC)
    assert len(out) == 1
    assert endpoint_error(out[0], p0, p1) < 2 * SPEC.resolution_m


def test_mask_to_segments_keeps_two_lanes_of_parallel_lines() -> None:
    lines = [line(90.0, (25.0, 0.0), 8.0), line(90.0, (25.6, 0.0), 8.0)]
    mask = np.zeros(SPEC.shape, dtype=bool)
    for p0, p1 in lines:
        mask |= exact_mask(SPEC, p0, p1, 0.3)
    out = mask_to_segments(mask, SPEC)
    assert len(out) == 2
    xs = sorted(float(s.midpoint[0]) for s in out)
    assert xs == pytest.approx([25.0, 25.6], abs=0.15)


def test_segments_to_array_empty() -> None:
    assert segments_to_array([]).shape == (0, 2, 2)
