from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mapcheck.logs.replay import open_log
from mapcheck.logs.writer import LogWriter
from tests.logs.helpers import DT_NS, SPEED_MPS, T0_NS, sweep, write_log

FORMATS = [("mcap", "log.mcap"), ("sqlite3", "log.db3"), ("ros1", "log.bag"), ("mcap", "folder"), ("sqlite3", "dir")]


@pytest.mark.parametrize(("fmt", "name"), FORMATS)
def test_all_formats_round_trip(tmp_path: Path, fmt: str, name: str) -> None:
    path = write_log(tmp_path / name, fmt, n=6)
    assert [p.name for p in tmp_path.iterdir()] == [name]  # nothing else left beside it
    with open_log(path) as replay:
        assert replay.roles.topic("lidar") == "/sensing/lidar/points"
        assert replay.pose_kind == "odometry"
        frames = list(replay.frames())
        assert len(frames) == 6
        f = frames[3]
        assert f.stamp_ns == T0_NS + 3 * DT_NS
        np.testing.assert_allclose(f.map_T_base.translation, [SPEED_MPS * 0.3, 0, 0], atol=1e-9)
        np.testing.assert_allclose(f.base_T_sensor.translation, [1.2, 0, 1.8])
        assert f.extrinsic_source == "tf"
        ref = sweep(f.stamp_ns, seed=3)
        np.testing.assert_array_equal(f.sweep.points_sensor, ref.points_sensor)
        np.testing.assert_array_equal(f.sweep.intensity, ref.intensity)
        assert f.sweep.ring is not None and f.sweep.ring.tolist() == ref.ring.tolist()  # type: ignore[union-attr]
        assert f.tracks is not None and f.tracks.stamp_ns == f.stamp_ns and f.tracks.n == 2
        np.testing.assert_allclose(f.tracks.xy_m[0], [13.0, 2.0])
        np.testing.assert_allclose(f.tracks.yaw_rad, [0, np.pi / 2], atol=1e-9)
        np.testing.assert_allclose(f.tracks.velocity_mps[1], [0, 1.2])
        assert f.tracks.label.tolist() == [1, 5]
        assert set(f.ground) == {"markings", "semantics"}
        m = f.ground["markings"]
        assert m.values.shape == (6, 8) and np.isnan(m.values[0, 0]) and m.values[2, 0] == pytest.approx(0.9)
        assert f.ground["semantics"].values[3, 3] == 1.0
        np.testing.assert_allclose(m.frame_T_grid.translation, [-0.8, -0.6, 0])
        assert not [i for i in replay.issues if i.severity != "info"]
        s = replay.summary()
        assert s["topics"]["/sensing/lidar/points"]["count"] == 6
        assert s["duration_s"] == pytest.approx(0.5, abs=1e-6)


def test_split_log_of_many_files_merges_in_time(tmp_path: Path) -> None:
    a = write_log(tmp_path / "a.mcap", "mcap", stamps=[T0_NS + k * DT_NS for k in range(5)])
    b = write_log(tmp_path / "b.bag", "ros1", stamps=[T0_NS + k * DT_NS for k in range(5, 10)])
    with open_log([b, a]) as replay:
        frames = list(replay.frames())
    # the sweep at the seam (k=4) lacks a pose after it only if files do not overlap: both carry their own poses
    stamps = [f.stamp_ns for f in frames]
    assert stamps == sorted(stamps) and len(stamps) >= 9


def test_writer_exception_leaves_nothing(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError), LogWriter(tmp_path / "x.mcap", "mcap") as w:
        w.write_lidar(sweep(1))
        raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_writer_overwrites_atomically(tmp_path: Path) -> None:
    write_log(tmp_path / "x.bag", "ros1", n=3)
    write_log(tmp_path / "x.bag", "ros1", n=4)
    with open_log(tmp_path / "x.bag") as replay:
        assert len(list(replay.frames())) == 4
    assert [p.name for p in tmp_path.iterdir()] == ["x.bag"]
