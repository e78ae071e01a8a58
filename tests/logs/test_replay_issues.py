from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import numpy as np
import pytest

from mapcheck.cli import main
from mapcheck.config import Config
from mapcheck.errors import LogError
from mapcheck.geo import SE2, SE3
from mapcheck.logs.msgs import SIM_TOPICS
from mapcheck.logs.replay import open_log
from mapcheck.logs.types import LidarSweep, PoseSample
from mapcheck.logs.writer import LogWriter
from tests.logs.helpers import DT_NS, NS, SPEED_MPS, T0_NS, as_written, pose_at, sweep, write_log


def kinds(replay: object) -> list[str]:
    return [i.kind for i in replay.issues]  # type: ignore[attr-defined]


def test_pose_interpolated_to_sweep_stamp(tmp_path: Path) -> None:
    stamps = [T0_NS + k * DT_NS + DT_NS // 4 for k in range(5)]  # sweeps a quarter period after each pose
    poses = [T0_NS + k * DT_NS for k in range(7)]
    path = write_log(tmp_path / "l.mcap", stamps=stamps, pose_stamps=poses, extras=False)
    with open_log(path) as r:
        frames = list(r.frames())
    assert len(frames) == 5
    for f in frames:
        t = (f.stamp_ns - T0_NS) / NS
        assert f.map_T_base.translation[0] == pytest.approx(SPEED_MPS * t, abs=1e-9)


def test_tf_chain_map_odom_base(tmp_path: Path) -> None:
    topics = {k: SIM_TOPICS[k] for k in ("lidar", "tf", "tf_static")} | {"pose": ("/unused", "nav_msgs/msg/Odometry")}
    map_T_odom = SE3.from_se2(SE2(100.0, 50.0, np.pi / 2))
    with LogWriter(tmp_path / "tf.bag", "ros1", topics) as w:
        w.write_static_tf(T0_NS, "base_link", "lidar", SE3.from_se2(SE2(0.5, 0, 0)))
        for k in range(8):
            t = T0_NS + k * DT_NS
            if k % 4 == 0:
                w.write_pose(PoseSample(t, map_T_odom), "map", "odom")
            w.write_pose(pose_at(t), "odom", "base_link")
            w.write_lidar(sweep(t + DT_NS // 2, seed=k))
    cfg = Config.default().merged({"logs": {"pose_topic": "/tf"}})
    with open_log(tmp_path / "tf.bag", cfg) as r:
        assert r.pose_kind == "tf"
        frames = list(r.frames())
        poses = list(r.iter_poses())
    assert len(frames) == 7 and len(poses) == 8
    for f in frames:
        x = SPEED_MPS * (f.stamp_ns - T0_NS) / NS
        np.testing.assert_allclose(f.map_T_base.translation, [100.0, 50.0 + x, 0.0], atol=1e-9)
        assert f.map_T_base.yaw_rad == pytest.approx(np.pi / 2)
        assert f.pose_source == "tf"


def test_gap_jump_and_out_of_order_are_reported_and_skipped(tmp_path: Path) -> None:
    half = DT_NS // 2
    stamps = [T0_NS + k * DT_NS + half for k in range(20)]
    stamps[12] = stamps[11] - half  # a sweep older than the one before
    poses = [T0_NS + k * DT_NS for k in range(21) if k not in (5, 6, 7, 8, 9)]  # 0.6 s hole

    def jumpy(t: int) -> PoseSample:
        p = pose_at(t)
        if t >= T0_NS + 16 * DT_NS:  # localization jumps 20 m sideways
            return PoseSample(t, SE3.from_se2(SE2(p.map_T_base.translation[0], 20.0, 0.0)), velocity_mps=p.velocity_mps)
        return p

    path = write_log(tmp_path / "g.db3", "sqlite3", stamps=stamps, pose_stamps=poses, pose_fn=jumpy, extras=False)
    with open_log(as_written(path)) as r:
        got = {f.stamp_ns for f in r.frames()}
        k = kinds(r)
        skipped = r.run_issues.skipped_frames
    assert {"pose_gap", "pose_jump", "out_of_order"} <= set(k)
    gap = {T0_NS + j * DT_NS + half for j in (4, 5, 6, 7, 8, 9)}
    assert not gap & got
    assert stamps[12] not in got
    assert T0_NS + 15 * DT_NS + half not in got  # between the last good pose and the jumped one
    assert T0_NS + 17 * DT_NS + half in got  # after the jump the track is consistent again
    assert len(got) == 20 - 6 - 1 - 1 and skipped == 8


def test_sweep_gap_and_clock_backwards(tmp_path: Path) -> None:
    stamps = [T0_NS + k * DT_NS for k in range(5)] + [T0_NS + 2 * NS + k * DT_NS for k in range(3)]
    stamps += [T0_NS - 60 * NS + k * DT_NS for k in range(4)]  # clock reset 60 s back
    path = write_log(tmp_path / "c.db3", "sqlite3", stamps=stamps, pose_stamps=stamps, extras=False)
    # interleave pose and sweep in write order: rewrite so each pose precedes its sweep in log time
    with open_log(as_written(path)) as r:
        frames = list(r.frames())
        k = kinds(r)
    assert "sweep_gap" in k and "clock_backwards" in k
    assert len(frames) >= 8
    assert [f for f in frames if f.stamp_ns < T0_NS]  # frames resume after the reset


def test_empty_and_nan_clouds(tmp_path: Path) -> None:
    def sw(t: int, k: int) -> LidarSweep:
        s = sweep(t, seed=k)
        if k == 2:
            return LidarSweep(t, "lidar", np.zeros((0, 3), np.float32), np.zeros(0, np.float32))
        if k == 3:
            pts = s.points_sensor.copy()
            pts[::2] = np.nan
            pts[1, 0] = np.inf
            return LidarSweep(t, "lidar", pts, s.intensity)
        return s

    path = write_log(tmp_path / "e.mcap", n=6, sweep_fn=sw, extras=False)
    with open_log(path) as r:
        frames = {f.stamp_ns: f for f in r.frames()}
        assert "empty_sweep" in kinds(r)
    assert T0_NS + 2 * DT_NS not in frames
    f3 = frames[T0_NS + 3 * DT_NS]
    assert f3.sweep.n_points == 99 and np.isfinite(f3.sweep.points_sensor).all()


def test_missing_topics_say_which_and_presets(tmp_path: Path) -> None:
    path = write_log(tmp_path / "p.mcap", n=3, extras=False)
    cfg = Config.default().merged({"logs": {"preset": "autoware"}})
    with open_log(path, cfg) as r, pytest.raises(LogError) as err:
        next(r.frames())
    msg = str(err.value)
    assert "lidar" in msg and "/sensing/lidar/concatenated/pointcloud" in msg
    assert "mapcheck" in msg and "autoware" in msg and "auto" in msg
    cfg = Config.default().merged({"logs": {"lidar_topic": "/velodyne_points"}})
    with open_log(path, cfg) as r, pytest.raises(LogError, match="/velodyne_points is not in the log"):
        next(r.frames())
    rc = main(["inspect", str(path), "--config", str(_toml(tmp_path, 'preset = "autoware"'))])
    assert rc == 0


def _toml(tmp_path: Path, body: str) -> Path:
    p = tmp_path / "c.toml"
    p.write_text(f"[logs]\n{body}\n")
    return p


def test_pose_only_log_has_poses_but_no_frames(tmp_path: Path) -> None:
    topics = {"pose": SIM_TOPICS["pose"], "tf": SIM_TOPICS["tf"], "gnss": SIM_TOPICS["gnss"]}
    with LogWriter(tmp_path / "p.bag", "ros1", topics) as w:
        for k in range(5):
            w.write_pose(pose_at(T0_NS + k * DT_NS))
    with open_log(tmp_path / "p.bag") as r:
        assert len(list(r.iter_poses())) == 5
        with pytest.raises(LogError, match="no lidar topic"):
            list(r.frames())


def test_ambiguous_lidar_names_candidates(tmp_path: Path) -> None:
    topics = dict(SIM_TOPICS) | {"lidar": ("/a/points", "sensor_msgs/msg/PointCloud2")}
    path = write_log(tmp_path / "a.mcap", n=2, extras=False, topics=topics)
    topics2 = dict(SIM_TOPICS) | {"lidar": ("/b/points", "sensor_msgs/msg/PointCloud2")}
    path2 = write_log(tmp_path / "b.mcap", n=2, extras=False, topics=topics2)
    with open_log([path, path2]) as r, pytest.raises(LogError, match="ambiguous: /a/points, /b/points"):
        next(r.frames())


def test_truncated_logs_fuse_what_is_readable(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for fmt, name in (("ros1", "t.bag"), ("mcap", "t.mcap")):
        path = write_log(tmp_path / name, fmt, n=20, extras=False)
        data = path.read_bytes()
        cut = tmp_path / f"cut_{name}"
        cut.write_bytes(data[: len(data) * 6 // 10])
        with open_log(cut) as r:
            frames = list(r.frames())
            trunc = [i for i in r.issues if i.kind == "log_truncated"]
        assert 5 <= len(frames) < 20
        assert trunc and "byte" in trunc[0].message
        assert main(["inspect", str(cut)]) == 0
        assert "log_truncated" in capsys.readouterr().out


def test_garbage_and_truncated_sqlite_are_one_line_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"not a bag at all" * 10)
    assert main(["inspect", str(junk)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("mapcheck: error: no readable drive log") and "Traceback" not in err
    path = write_log(tmp_path / "s.db3", "sqlite3", n=10, extras=False)
    cut = tmp_path / "cut.db3"
    cut.write_bytes(path.read_bytes()[:5000])
    assert main(["inspect", str(cut)]) == 2
    assert "cannot be read" in capsys.readouterr().err
    # a split log keeps going when one file is unreadable
    with open_log([path, junk]) as r:
        assert len(list(r.frames())) == 10
        assert "unreadable_file" in kinds(r)


def test_unknown_message_type_is_reported_not_fatal(tmp_path: Path) -> None:
    path = write_log(tmp_path / "u.db3", "sqlite3", n=4)
    con = sqlite3.connect(path)
    con.execute("DELETE FROM message_definitions WHERE topic_type LIKE 'mapcheck_msgs/%'")
    con.execute("UPDATE topics SET type = 'vendor_msgs/msg/Blob' WHERE type LIKE 'mapcheck_msgs/%'")
    con.commit()
    con.close()
    cfg = Config.default().merged({"logs": {"tracks_topic": "/perception/tracked_objects"}})
    with open_log(path, cfg) as r:
        frames = list(r.frames())
        assert len(frames) == 4 and all(f.tracks is None for f in frames)
        problem = r.roles.choices["tracks"].problem or ""
        assert "vendor_msgs/msg/Blob" in problem


def test_inspect_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = write_log(tmp_path / "i.mcap", n=5)
    assert main(["inspect", str(path), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["roles"]["lidar"]["topic"] == "/sensing/lidar/points"
    assert info["topics"]["/sensing/lidar/points"]["count"] == 5
    assert info["checks"]["frames"] == 5 and info["pose_source"] == "odometry"
    assert info["duration_s"] == pytest.approx(0.4, abs=1e-6)


@pytest.mark.parametrize(("fmt", "name"), [("ros1", "a.bag"), ("mcap", "a.mcap"), ("sqlite3", "a.db3")])
def test_corrupt_bytes_never_traceback(tmp_path: Path, capsys: pytest.CaptureFixture[str], fmt: str,
                                       name: str) -> None:
    data = write_log(tmp_path / name, fmt, n=12).read_bytes()
    rng = np.random.default_rng(7)
    for trial in range(4):
        b = bytearray(data)
        at = int(len(b) * rng.uniform(0.1, 0.9))
        b[at : at + 64] = rng.integers(0, 256, 64, dtype=np.uint8).tobytes()
        bad = tmp_path / f"bad{trial}_{name}"
        bad.write_bytes(bytes(b))
        rc = main(["inspect", str(bad)])
        captured = capsys.readouterr()
        assert rc in (0, 2)
        assert "Traceback" not in captured.err and "Warning" not in captured.err
        if rc == 2:
            assert captured.err.startswith("mapcheck: error: ")
