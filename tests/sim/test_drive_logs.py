"""Drive logs: every format reads back with rosbags' AnyReader, same seed gives identical messages."""

from __future__ import annotations

import hashlib
import math
from functools import cache
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from mapcheck.hdmap.model import HDMap
from mapcheck.logs.msgs import SIM_TOPICS
from mapcheck.sim.drive import DriveConfig, DriveSummary, drive
from mapcheck.sim.scene import Scene
from tests.sim.test_drive_fixture import grid_town, town_scene


@cache
def town() -> tuple[HDMap, Scene]:
    m = grid_town(3, 3, spacing_m=60.0)
    return m, town_scene(m)


def run(out: Path, fmt: str = "mcap", seed: int = 1, duration_s: float = 1.5) -> DriveSummary:
    m, sc = town()
    return drive(m, sc, out, DriveConfig(duration_s=duration_s, seed=seed, fmt=fmt, n_vehicles=6, n_pedestrians=0))


def read_all(path: Path) -> tuple[str, dict[str, int], dict[str, str]]:
    """(sha256 over topic, log time and raw bytes of every message, counts per topic, type per topic)."""
    h = hashlib.sha256()
    counts: dict[str, int] = {}
    types: dict[str, str] = {}
    with AnyReader([path]) as reader:
        for conn, t, raw in reader.messages():
            h.update(conn.topic.encode())
            h.update(int(t).to_bytes(8, "little"))
            h.update(bytes(raw))
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
            types[conn.topic] = conn.msgtype
    return h.hexdigest(), counts, types


def test_same_seed_gives_identical_logs(tmp_path: Path) -> None:
    a = run(tmp_path / "a.mcap")
    b = run(tmp_path / "b.mcap")
    c = run(tmp_path / "c.mcap", seed=2)
    ha, ca, _ = read_all(tmp_path / "a.mcap")
    hb, _, _ = read_all(tmp_path / "b.mcap")
    hc, _, _ = read_all(tmp_path / "c.mcap")
    assert ha == hb and ha != hc
    assert ca == a.messages == b.messages
    assert np.array_equal(a.ego_trace, b.ego_trace)
    assert c.messages


@pytest.mark.parametrize("fmt,name", [("mcap", "log.mcap"), ("sqlite3", "log_db3"), ("ros1", "log.bag")])
def test_every_format_reads_back(tmp_path: Path, fmt: str, name: str) -> None:
    s = run(tmp_path / name, fmt=fmt, duration_s=1.0)
    _, counts, types = read_all(tmp_path / name)
    assert counts == s.messages
    want = {topic: msgtype for topic, msgtype in SIM_TOPICS.values()}
    for topic, msgtype in types.items():
        assert want[topic].split("/")[-1] == msgtype.split("/")[-1]
    assert set(types) == set(want)
    assert counts[SIM_TOPICS["lidar"][0]] == 11 and counts[SIM_TOPICS["pose"][0]] == 21
    assert counts[SIM_TOPICS["markings"][0]] == 6 and counts[SIM_TOPICS["tf_static"][0]] == 2
    with AnyReader([tmp_path / name]) as reader:
        conns = [c for c in reader.connections if c.topic == SIM_TOPICS["lidar"][0]]
        stamps: dict[str, set[int]] = {}
        for conn, t, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            st = msg.header.stamp if hasattr(msg, "header") else msg.transforms[0].header.stamp
            stamp = st.sec * 1_000_000_000 + (st.nanosec if hasattr(st, "nanosec") else st.nsec)
            assert stamp == t  # log time is the message stamp
            stamps.setdefault(conn.topic, set()).add(stamp)
            if conn in conns and conn.topic == SIM_TOPICS["lidar"][0]:
                assert [f.name for f in msg.fields][:4] == ["x", "y", "z", "intensity"]
                assert "ring" in [f.name for f in msg.fields] and msg.header.frame_id == "lidar"
    # every lidar sweep has a pose and a tracks message with the very same stamp
    lid = stamps[SIM_TOPICS["lidar"][0]]
    assert lid <= stamps[SIM_TOPICS["pose"][0]] and lid == stamps[SIM_TOPICS["tracks"][0]]


def test_lidar_points_land_on_the_map_where_the_pose_says(tmp_path: Path) -> None:
    """Read one sweep and its odometry back and check the ground points lie at z ~ 0 in the map frame."""
    run(tmp_path / "g.mcap", duration_s=0.5)
    from mapcheck.geo import SE3
    pose_T: dict[int, SE3] = {}
    cloud = None
    with AnyReader([tmp_path / "g.mcap"]) as reader:
        for conn, t, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == SIM_TOPICS["pose"][0]:
                p, q = msg.pose.pose.position, msg.pose.pose.orientation
                pose_T[t] = SE3.from_quat((p.x, p.y, p.z), (q.x, q.y, q.z, q.w))
            elif conn.topic == SIM_TOPICS["lidar"][0] and cloud is None:
                raw_pts = np.frombuffer(bytes(msg.data), np.uint8).reshape(-1, msg.point_step)
                xyz = raw_pts[:, :12].copy().view(np.float32).reshape(-1, 3).astype(np.float64)
                cloud = (t, xyz)
    assert cloud is not None
    t, xyz = cloud
    m_pts = pose_T[t].compose(SE3(np.eye(3), np.array([1.0, 0.0, 1.9]))).apply(xyz)
    near = np.hypot(*(m_pts[:, :2] - pose_T[t].translation[:2]).T) < 20
    low = m_pts[near & (m_pts[:, 2] < 0.5)]
    assert low.shape[0] > 1000
    assert abs(float(np.median(low[:, 2]))) < 0.1
    assert math.isfinite(float(low[:, 0].mean()))


@pytest.mark.parametrize("fmt,name", [("mcap", "r.mcap"), ("ros1", "r.bag")])
def test_mapcheck_replay_reads_the_drive(tmp_path: Path, fmt: str, name: str) -> None:
    from mapcheck.logs.replay import open_log

    s = run(tmp_path / name, fmt=fmt, duration_s=1.0)
    with open_log(tmp_path / name) as replay:
        frames = list(replay.frames())
        assert replay.roles.topic("lidar") == SIM_TOPICS["lidar"][0]
    assert len(frames) == s.messages[SIM_TOPICS["lidar"][0]]
    f = frames[-1]
    assert f.extrinsic_source == "tf"
    assert np.allclose(f.base_T_sensor.translation, [1.0, 0.0, 1.9])
    assert f.sweep.n_points > 10_000 and f.sweep.ring is not None
    assert f.tracks is not None and f.tracks.stamp_ns == f.stamp_ns
    assert set(f.ground) == {"markings", "semantics"}
    # replayed pose is the localized one: within a few cm of the true trace
    t_idx = int(round((f.stamp_ns - frames[0].stamp_ns) / 5e7))
    truth = s.ego_trace[t_idx]
    assert np.hypot(*(f.map_T_base.translation[:2] - truth[1:3])) < 0.3


def test_gnss_fixes_are_wgs84_near_the_true_pose(tmp_path: Path) -> None:
    m, _ = town()
    s = run(tmp_path / "gnss.mcap", duration_s=3.0)
    errors = []
    t0 = None
    with AnyReader([tmp_path / "gnss.mcap"]) as reader:
        for conn, t, raw in reader.messages():
            if conn.topic != SIM_TOPICS["gnss"][0]:
                continue
            msg = reader.deserialize(raw, conn.msgtype)
            t0 = t if t0 is None else t0
            xy = m.frame.from_wgs84(np.array([[msg.longitude, msg.latitude]]))[0]
            truth = s.ego_trace[int(round((t - t0) / 5e7))]
            errors.append(float(np.hypot(*(xy - truth[1:3]))))
            assert msg.position_covariance[0] == pytest.approx(0.25)
    assert len(errors) == 31
    assert 0.1 < float(np.mean(errors)) < 1.2 and max(errors) < 2.5


def test_scene_window_renews_only_near_inner_edges() -> None:
    from mapcheck.sim.drive import SceneWindow

    m, sc = town()
    made: list[tuple[float, float, float, float]] = []

    def make(b: tuple[float, float, float, float]) -> Scene:
        made.append(b)
        return sc

    win = SceneWindow(make, world_bounds=(0.0, 0.0, 2000.0, 2000.0), half_m=260.0, renew_m=140.0)
    win.at(np.array([1000.0, 1000.0]))
    win.at(np.array([1100.0, 1000.0]))  # 160 m from the window's edge: keep
    assert len(made) == 1
    win.at(np.array([1130.0, 1000.0]))  # within 140 m: renew around here
    assert len(made) == 2 and made[1][0] == pytest.approx(870.0)
    win.at(np.array([60.0, 60.0]))  # near the world's corner the clipped edges never force a renewal
    win.at(np.array([20.0, 20.0]))
    assert len(made) == 3 and made[2][:2] == (-50.0, -50.0)
