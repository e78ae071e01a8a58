"""Other pose inputs, Autoware tracks, extrinsics from config, time windows, bounded buffers, file naming."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from mapcheck.config import Config
from mapcheck.logs.msgs import SIM_TOPICS
from mapcheck.logs.replay import open_log
from mapcheck.logs.types import GnssFix
from mapcheck.logs.writer import LogWriter
from tests.logs.helpers import DT_NS, NS, SPEED_MPS, T0_NS, pose_at, sweep, write_log

AUTOWARE_MSGS = {
    "unique_identifier_msgs/msg/UUID": "uint8[16] uuid",
    "autoware_perception_msgs/msg/ObjectClassification": "uint8 CAR=1\nuint8 label\nfloat32 probability",
    "autoware_perception_msgs/msg/Shape": (
        "uint8 type\ngeometry_msgs/Polygon footprint\ngeometry_msgs/Vector3 dimensions"
    ),
    "autoware_perception_msgs/msg/TrackedObjectKinematics": (
        "geometry_msgs/PoseWithCovariance pose_with_covariance\nuint8 orientation_availability\n"
        "geometry_msgs/TwistWithCovariance twist_with_covariance\n"
        "geometry_msgs/AccelWithCovariance acceleration_with_covariance\nbool is_stationary"
    ),
    "autoware_perception_msgs/msg/TrackedObject": (
        "unique_identifier_msgs/UUID object_id\nfloat32 existence_probability\n"
        "ObjectClassification[] classification\nTrackedObjectKinematics kinematics\nShape shape"
    ),
    "autoware_perception_msgs/msg/TrackedObjects": "std_msgs/Header header\nTrackedObject[] objects",
}


def _store() -> Any:
    store = get_typestore(Stores.ROS2_HUMBLE)
    types: dict[str, Any] = {}
    for name, text in AUTOWARE_MSGS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def _header(T: Any, t: int, frame: str) -> Any:
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=t // NS, nanosec=t % NS), frame_id=frame)


def _pose_msg(T: Any, x: float, y: float) -> Any:
    return T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
                                       orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0))


def _autoware_log(path: Path, pose_type: str) -> Path:
    """An Autoware-named log with PoseStamped or PoseWithCovarianceStamped poses and TrackedObjects."""
    store = _store()
    T = store.types
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        lid = w.add_connection("/sensing/lidar/concatenated/pointcloud", "sensor_msgs/msg/PointCloud2", typestore=store)
        pose = w.add_connection("/localization/pose", pose_type, typestore=store)
        trk = w.add_connection("/perception/object_recognition/tracking/objects",
                               "autoware_perception_msgs/msg/TrackedObjects", typestore=store)
        from mapcheck.logs.pointcloud import encode_pointcloud2

        for k in range(6):
            t = T0_NS + k * DT_NS
            p = _pose_msg(T, SPEED_MPS * k * 0.1, 0.0)
            if pose_type.endswith("PoseStamped"):
                msg = T[pose_type](header=_header(T, t, "map"), pose=p)
            else:
                cov = T["geometry_msgs/msg/PoseWithCovariance"](pose=p, covariance=np.zeros(36))
                msg = T[pose_type](header=_header(T, t, "map"), pose=cov)
            w.write(pose, t, store.serialize_cdr(msg, pose_type))
            w.write(lid, t, store.serialize_cdr(encode_pointcloud2(sweep(t, seed=k, frame_id="base_link"), store,
                                                                    _header(T, t, "base_link")),
                                                 "sensor_msgs/msg/PointCloud2"))
            zero_cov = np.zeros(36)
            kin = T["autoware_perception_msgs/msg/TrackedObjectKinematics"](
                pose_with_covariance=T["geometry_msgs/msg/PoseWithCovariance"](pose=_pose_msg(T, 5.0, 1.0),
                                                                              covariance=zero_cov),
                orientation_availability=1,
                twist_with_covariance=T["geometry_msgs/msg/TwistWithCovariance"](
                    twist=T["geometry_msgs/msg/Twist"](linear=T["geometry_msgs/msg/Vector3"](x=3.0, y=0.0, z=0.0),
                                                       angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)),
                    covariance=zero_cov),
                acceleration_with_covariance=T["geometry_msgs/msg/AccelWithCovariance"](
                    accel=T["geometry_msgs/msg/Accel"](linear=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                                                       angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)),
                    covariance=zero_cov),
                is_stationary=False)
            obj = T["autoware_perception_msgs/msg/TrackedObject"](
                object_id=T["unique_identifier_msgs/msg/UUID"](uuid=np.arange(16, dtype=np.uint8)),
                existence_probability=0.9,
                classification=[T["autoware_perception_msgs/msg/ObjectClassification"](label=7, probability=0.8)],
                kinematics=kin,
                shape=T["autoware_perception_msgs/msg/Shape"](type=0, footprint=T["geometry_msgs/msg/Polygon"](
                    points=[]), dimensions=T["geometry_msgs/msg/Vector3"](x=0.6, y=0.5, z=1.7)))
            objs = T["autoware_perception_msgs/msg/TrackedObjects"](header=_header(T, t, "map"), objects=[obj])
            w.write(trk, t, store.serialize_cdr(objs, "autoware_perception_msgs/msg/TrackedObjects"))
    return path


@pytest.mark.parametrize("pose_type", ["geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PoseWithCovarianceStamped"])
def test_autoware_preset_pose_types_and_tracks(tmp_path: Path, pose_type: str) -> None:
    path = _autoware_log(tmp_path / "aw", pose_type)
    cfg = Config.default().merged({"logs": {"pose_topic": "/localization/pose"}})
    with open_log(path, cfg) as r:
        assert r.roles.topic("lidar") == "/sensing/lidar/concatenated/pointcloud"
        assert r.roles.choices["tracks"].msgtype == "autoware_perception_msgs/msg/TrackedObjects"
        frames = list(r.frames())
    assert len(frames) == 6 and frames[0].pose_source == "pose"
    np.testing.assert_allclose(frames[2].map_T_base.translation, [1.0, 0, 0], atol=1e-9)
    tr = frames[2].tracks
    assert tr is not None and tr.n == 1 and tr.label.tolist() == [5]  # pedestrian
    np.testing.assert_allclose(tr.velocity_mps[0], [3.0, 0.0])
    np.testing.assert_allclose(tr.size_m[0], [0.6, 0.5], rtol=1e-6)
    assert frames[0].extrinsic_source == "tf"  # cloud already in base_link


def test_gnss_only_log_replays_frames(tmp_path: Path) -> None:
    topics = {k: SIM_TOPICS[k] for k in ("lidar", "gnss", "tf_static")}
    with LogWriter(tmp_path / "g.mcap", "mcap", topics) as w:
        for k in range(12):
            t = T0_NS + k * DT_NS
            w.write_gnss(GnssFix(t, 49.0, 8.4 + k * 1e-5, 120.0, 0, 0.5))  # east at ~7.3 m/s
            w.write_lidar(sweep(t + DT_NS // 2, seed=k))
    with open_log(tmp_path / "g.mcap") as r:
        assert r.pose_kind == "gnss"
        frames = list(r.frames())
        kinds = {i.kind for i in r.issues}
    assert len(frames) == 11 and "extrinsic_default" in kinds
    assert all(f.extrinsic_source == "identity" for f in frames)
    for f in frames:
        assert abs(f.map_T_base.yaw_rad) < 0.01  # heading east from motion
    assert r.map_frame is not None and r.map_frame.origin_lat == pytest.approx(49.0)


def test_config_extrinsic_and_time_window(tmp_path: Path) -> None:
    topics = {k: SIM_TOPICS[k] for k in ("lidar", "pose", "tf")}
    with LogWriter(tmp_path / "x.bag", "ros1", topics) as w:
        for k in range(30):
            t = T0_NS + k * DT_NS
            w.write_pose(pose_at(t))
            w.write_lidar(sweep(t, seed=k))
    cfg = Config.default().merged({"logs": {"lidar_extrinsic": "1.5,0,2.0,0,0,90"}})
    with open_log(tmp_path / "x.bag", cfg) as r:
        frames = list(r.frames(T0_NS + 10 * DT_NS, T0_NS + 14 * DT_NS))
    assert [f.stamp_ns for f in frames] == [T0_NS + k * DT_NS for k in range(10, 15)]
    ext = frames[0].base_T_sensor
    assert frames[0].extrinsic_source == "config"
    np.testing.assert_allclose(ext.translation, [1.5, 0, 2.0])
    assert ext.yaw_rad == pytest.approx(np.pi / 2)


def test_buffers_stay_bounded_on_a_long_log(tmp_path: Path) -> None:
    n = 600  # one minute at 10 Hz with 50 Hz odometry
    stamps = [T0_NS + k * DT_NS for k in range(n)]
    poses = [T0_NS + k * DT_NS // 5 for k in range(5 * n + 5)]

    def tiny(t: int, k: int) -> Any:
        return sweep(t, n=8, seed=k)

    path = write_log(tmp_path / "long.mcap", stamps=stamps, pose_stamps=poses, sweep_fn=tiny, extras=False)
    with open_log(path) as r:
        count = sum(1 for _ in r.frames())
        stats = dict(r.stats)
    assert count == n
    assert stats["pending_sweeps"] <= 2 and stats["pose_samples"] <= 20


def test_folder_of_files_and_odd_names(tmp_path: Path) -> None:
    folder = tmp_path / "split"
    folder.mkdir()
    write_log(folder / "part0.db3", "sqlite3", stamps=[T0_NS + k * DT_NS for k in range(4)], extras=False)
    write_log(folder / "part1.db3", "sqlite3", stamps=[T0_NS + k * DT_NS for k in range(4, 8)], extras=False)
    with open_log(folder) as r:
        assert len(r.sources) == 2 and len(list(r.frames())) == 8
    odd = write_log(tmp_path / "drive.log", "ros1", n=3, extras=False)  # a ROS 1 bag without .bag suffix
    with open_log(odd) as r:
        assert r.sources[0].fmt == "ros1" and len(list(r.frames())) == 3
    mcap_folder = write_log(tmp_path / "ros2bag", "mcap", n=3, extras=False)
    assert (mcap_folder / "metadata.yaml").is_file()
    copy = tmp_path / "copy"
    shutil.copytree(mcap_folder, copy)
    (copy / "metadata.yaml").unlink()  # a rosbag2 folder that lost its metadata.yaml
    with open_log(copy) as r:
        assert len(list(r.frames())) == 3
