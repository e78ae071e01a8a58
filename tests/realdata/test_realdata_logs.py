from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from mapcheck.cli import main
from mapcheck.config import Config
from mapcheck.errors import LogError
from mapcheck.logs.replay import open_log

LOGS = ["embag_test.bag", "robot_localization_test1.bag", "autoware_tools_bag_ego_trajectory.db3"]


@pytest.mark.parametrize("name", LOGS)
def test_every_bag_inspects(realdata: Path, name: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["inspect", str(realdata / "logs" / name), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["duration_s"] > 0 and info["topics"]
    assert info["roles"]["pose"]["topic"] is not None
    assert "Traceback" not in json.dumps(info)


def test_embag_luminar_sweeps_decode(realdata: Path) -> None:
    with open_log(realdata / "logs" / "embag_test.bag") as r:
        assert r.roles.topic("lidar") == "/luminar_pointcloud"
        sweeps = list(r.sweeps())
        assert len(sweeps) == 5
        for s in sweeps:
            assert 35_000 <= s.n_points <= 37_000
            assert np.isfinite(s.points_sensor).all()
            assert s.ring is not None and set(np.unique(s.ring)) <= {0, 1, 2, 3}  # laser_id
            assert s.intensity_scale == 2.0 and 0 <= s.intensity.min() and s.intensity.max() <= 2.0
            assert 200 < float(np.hypot(s.points_sensor[:, 0], s.points_sensor[:, 1]).max()) < 300
        # the bag's Odometry runs on a simulator clock (60 s) while the lidar carries 2020 stamps: replay must say so
        frames = list(r.frames())
        assert frames == []
        missing = [i for i in r.issues if i.kind == "pose_missing"]
        assert len(missing) == 5 and "clocks differ" in missing[0].message


def test_robot_localization_odometry_and_navsatfix_tracks(realdata: Path) -> None:
    path = realdata / "logs" / "robot_localization_test1.bag"
    with open_log(path) as r:
        odom = list(r.iter_poses())
        assert len(odom) == 3952 and odom[0].source == "odometry"
        with pytest.raises(LogError, match="no lidar topic"):
            next(r.frames())
    cfg = Config.default().merged({"logs": {"pose_topic": "/fix", "max_gap_s": 2.0}})
    with open_log(path, cfg) as r:
        gnss = list(r.iter_poses())
        assert r.map_frame is not None and r.map_frame.origin_lat == pytest.approx(42.3758, abs=1e-3)
    assert 900 <= len(gnss) <= 989 and all(p.source == "gnss" for p in gnss)
    xy = np.array([p.map_T_base.translation[:2] for p in gnss])
    step = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    assert step.max() < 10.0  # a 395 s Husky drive: no teleporting
    assert 10.0 < float(np.linalg.norm(xy.max(axis=0) - xy.min(axis=0))) < 2000.0
    moving = step > 0.3
    heading = np.arctan2(np.diff(xy[:, 1]), np.diff(xy[:, 0]))[moving]
    yaw = np.array([p.map_T_base.yaw_rad for p in gnss[1:]])[moving]
    err = np.abs((yaw - heading + math.pi) % (2 * math.pi) - math.pi)
    assert float(np.median(err)) < 0.3  # heading from motion follows the track


def test_autoware_db3_without_metadata(realdata: Path) -> None:
    path = realdata / "logs" / "autoware_tools_bag_ego_trajectory.db3"
    assert not (path.parent / "metadata.yaml").exists()
    with open_log(path) as r:
        assert r.roles.topic("pose") == "/localization/kinematic_state"
        poses = list(r.iter_poses())
        assert r.summary()["topics"]["/localization/kinematic_state"]["count"] == 2130
    assert len(poses) == 2130
    np.testing.assert_allclose(poses[0].map_T_base.translation, [966.5026, 1036.0884, 100.0], atol=1e-3)
    assert all(b.stamp_ns > a.stamp_ns for a, b in zip(poses, poses[1:], strict=False))
