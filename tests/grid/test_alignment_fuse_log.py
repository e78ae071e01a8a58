"""A map stop line rasterized through GridSpec lands on the paint's intensity peak; fuse_log semantics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mapcheck.config import Config
from mapcheck.geo import SE2
from mapcheck.grid.fusion import fuse_log
from mapcheck.logs.types import PoseSample
from tests.grid.synthetic import Paint, make_frame

NS = 1_000_000_000
T0 = 1_650_000_000 * NS


def _drive(yaw: float, n: int = 10):
    """The ego drives along ``yaw`` towards a 0.5 m wide stop line across its lane, 14 m ahead at the end."""
    ego_end = SE2(120.0, -40.0, yaw)
    line_c = ego_end.apply(np.array([[14.0, 0.0]]))[0]
    paint = Paint(float(line_c[0]), float(line_c[1]), yaw, 0.5, 7.0)
    frames = []
    for i in range(n):
        back = (n - 1 - i) * 0.8
        ego = SE2(ego_end.x_m - back * math.cos(yaw), ego_end.y_m - back * math.sin(yaw), yaw)
        frames.append(make_frame(T0 + i * NS // 10, ego, [], [paint], n_beams=64, fov_deg=(-25.0, 2.0),
                                 n_azimuth=1800))
    # The map's stop line: the paint's centreline (map frame), 7 m long.
    d = np.array([-math.sin(yaw), math.cos(yaw)]) * 3.5
    return frames, np.array([line_c - d, line_c + d])


def _check(grid_frame, line_map):
    spec = grid_frame.spec
    ego_T_map = grid_frame.map_T_ego.inverse()
    line_ego = ego_T_map.apply(np.column_stack([line_map, np.zeros(2)]))[:, :2]
    mask = spec.rasterize_lines([line_ego], width_m=0.26)
    inten = grid_frame.channel("intensity")
    # Along the ego x axis at several lateral offsets: the intensity peak is within one cell of the line's cells.
    hits = 0
    for y in (-2.5, -1.0, 0.0, 1.0, 2.5):
        xs = np.arange(8.0, 20.0, 0.13)
        r, c, _ = spec.ego_to_index(np.column_stack([xs, np.full_like(xs, y)]))
        prof = inten[r, c]
        if prof.max() < 0.5:
            continue
        hits += 1
        peak_r = r[int(np.argmax(prof))]
        line_rows = r[mask[r, c] > 0]
        assert line_rows.size and np.min(np.abs(line_rows - peak_r)) <= 1, (y, peak_r, line_rows)
    assert hits >= 3


@pytest.mark.parametrize("yaw_deg", [0.0, 37.0, -120.0])
def test_stop_line_lands_on_intensity_peak(yaw_deg):
    frames, line = _drive(math.radians(yaw_deg))
    (g,) = list(fuse_log(frames, times_ns=[frames[-1].stamp_ns]))
    _check(g, line)


def test_stop_line_alignment_through_a_written_log(tmp_path):
    writer = pytest.importorskip("mapcheck.logs.writer")
    replay = pytest.importorskip("mapcheck.logs.replay")
    frames, line = _drive(math.radians(61.0), n=8)
    log = tmp_path / "drive.mcap"
    with writer.LogWriter(log, "mcap") as w:
        w.write_static_tf(T0, "base_link", "lidar", frames[0].base_T_sensor)
        for fr in frames:
            w.write_pose(PoseSample(fr.stamp_ns, fr.map_T_base))
            w.write_lidar(fr.sweep)
        w.write_pose(PoseSample(frames[-1].stamp_ns + NS // 10, frames[-1].map_T_base))
    with replay.open_log(str(log), Config.default()) as rep:
        grids = list(fuse_log(rep, every_n=4))
    assert len(grids) == 2 and grids[-1].stamp_ns == frames[-1].stamp_ns
    assert grids[-1].tracks_derived  # no tracks in the log
    _check(grids[-1], line)


def test_fuse_log_times_and_every_n():
    frames = [make_frame(T0 + i * NS // 10, SE2(float(i), 0.0, 0.0), [], n_beams=8, fov_deg=(-20.0, -5.0),
                         n_azimuth=128) for i in range(10)]
    got = list(fuse_log(frames, times_ns=[T0 + 250_000_000, T0 + 600_000_000, T0 + 99 * NS]))
    assert [g.stamp_ns for g in got] == [T0 + 200_000_000, T0 + 600_000_000, T0 + 900_000_000]
    assert [g.stamp_ns for g in fuse_log(frames, every_n=3)] == [T0 + k * 100_000_000 for k in (2, 5, 8)]
    np.testing.assert_allclose(got[1].map_T_ego.translation, [6.0, 0.0, 0.0])
    with pytest.raises(ValueError):
        list(fuse_log(frames))
    with pytest.raises(ValueError):
        list(fuse_log(frames, every_n=0))
