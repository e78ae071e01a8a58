from __future__ import annotations

import math

import numpy as np
import pytest

from mapcheck.geo import SE2, SE3
from mapcheck.grid.spec import GridSpec
from mapcheck.model.targets import (
    TargetConfig,
    direction_map,
    distance_map,
    foreground_fraction,
    line_width_m,
    lines_map_to_ego,
    make_targets,
    offset_map,
    stopline_mask,
)


def one_pixel(h: int = 30, w: int = 40, r: int = 10, c: int = 12) -> np.ndarray:
    m = np.zeros((h, w), np.uint8)
    m[r, c] = 1
    return m


def test_single_pixel_distance_values_exact() -> None:
    d = distance_map(one_pixel(), d_thresh=10)
    assert d.dtype == np.float32
    assert d[10, 12] == 1.0
    assert d[10, 15] == pytest.approx(0.7)  # 3 cells away
    assert d[13, 16] == pytest.approx(0.5)  # 3-4-5: 5 cells away
    assert d[10, 22] == 0.0  # exactly d_thresh away
    assert d[25, 35] == 0.0  # beyond: clipped
    assert d[11, 13] == pytest.approx(1 - math.sqrt(2) / 10, abs=1e-6)
    assert d.min() >= 0.0 and d.max() <= 1.0


def test_single_pixel_direction_vectors_exact() -> None:
    off = offset_map(one_pixel())
    assert off[:, 13, 16].tolist() == [-3.0, -4.0]  # (row, col) offset to the pixel
    assert off[:, 10, 12].tolist() == [0.0, 0.0]
    e = direction_map(one_pixel(), dir_norm=10.0)
    np.testing.assert_allclose(e[:, 13, 16], [-0.3, -0.4], atol=1e-7)  # |off| = 5 < 10: off / 10
    np.testing.assert_allclose(e[:, 10, 32], [0.0, -1.0], atol=1e-7)  # |off| = 20 > 10: unit vector
    np.testing.assert_allclose(e[:, 22, 0], [-12 / math.hypot(12, 12), 12 / math.hypot(12, 12)], atol=1e-6)
    assert np.all(np.hypot(e[0], e[1]) <= 1.0 + 1e-6)


def test_line_nearest_points() -> None:
    m = np.zeros((20, 20), np.uint8)
    m[5, 2:9] = 1  # a horizontal line, cols 2..8
    off = offset_map(m)
    assert off[:, 9, 5].tolist() == [-4.0, 0.0]  # straight up to the line
    assert off[:, 9, 12].tolist() == [-4.0, -4.0]  # to the end point (5, 8)
    assert off[:, 5, 0].tolist() == [0.0, 2.0]
    d = distance_map(m, d_thresh=8)
    assert d[9, 5] == pytest.approx(0.5)
    assert d[9, 12] == pytest.approx((8 - math.sqrt(32)) / 8, abs=1e-6)
    assert np.all(d[5, 2:9] == 1.0)


def test_make_targets_matches_parts_and_empty_mask() -> None:
    m = np.zeros((24, 16), np.uint8)
    m[3:5, 4:12] = 1
    t = make_targets(m, TargetConfig(d_thresh=6, dir_norm=4.0))
    np.testing.assert_array_equal(t["dist"], distance_map(m, 6))
    np.testing.assert_allclose(t["dir"], direction_map(m, 4.0), atol=1e-7)
    empty = make_targets(np.zeros((8, 8), np.uint8))
    assert empty["mask"].sum() == 0 and not empty["dist"].any() and not empty["dir"].any()
    assert empty["dir"].shape == (2, 8, 8)
    assert not distance_map(np.zeros((5, 5))).any()
    assert not direction_map(np.zeros((5, 5))).any()


def test_target_config_validated() -> None:
    with pytest.raises(ValueError, match="d_thresh"):
        TargetConfig(d_thresh=0)
    with pytest.raises(ValueError, match="dir_norm"):
        TargetConfig(dir_norm=0.0)


def test_mask_from_ego_lines_lands_on_the_right_cells() -> None:
    spec = GridSpec(resolution_m=0.25, ahead_m=12.0, behind_m=4.0, side_m=8.0, multiple=16)
    line = np.array([[5.1, -2.0], [5.1, 2.0]])  # 5.1 m ahead, across the lane
    mask = stopline_mask(spec, [line], 0.25)
    rows, cols = np.nonzero(mask)
    assert set(rows.tolist()) == {int((12.0 - 5.1) / 0.25)}  # row 27
    assert cols.min() == pytest.approx((8.0 - 2.0) / 0.25, abs=1) and cols.max() == pytest.approx(40, abs=1)
    assert stopline_mask(spec, []).shape == (64, 64) and not stopline_mask(spec, []).any()
    assert foreground_fraction([mask]) == pytest.approx(mask.sum() / mask.size)
    assert foreground_fraction([]) == 0.0


def test_lines_map_to_ego_and_width_tag() -> None:
    map_T_ego = SE3.from_se2(SE2(100.0, 50.0, math.pi / 2))  # ego at (100, 50) heading north
    ego = lines_map_to_ego([np.array([[100.0, 55.0], [98.0, 55.0]])], map_T_ego)[0]
    np.testing.assert_allclose(ego, [[5.0, 0.0], [5.0, 2.0]], atol=1e-9)
    assert line_width_m({"width": "0.5"}) == 0.5
    assert line_width_m({"width": "wide"}) == 0.3
    assert line_width_m(None) == 0.3
