"""Autoware object lists in logs without embedded message definitions (ROS 2 Humble sqlite3 bags)."""

from __future__ import annotations

import math
import sqlite3
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mapcheck.config import Config
from mapcheck.grid.fusion import Fuser
from mapcheck.logs.autoware_msgs import OBJECT_LIST_TYPES, PACKAGES, message_texts, object_list_kind
from mapcheck.logs.msgs import typestore
from mapcheck.logs.pointcloud import encode_pointcloud2
from mapcheck.logs.replay import open_log
from tests.logs.helpers import DT_NS, NS, SPEED_MPS, T0_NS, sweep

LIDAR = ("/sensing/lidar/concatenated/pointcloud", "sensor_msgs/msg/PointCloud2")
POSE = ("/localization/kinematic_state", "nav_msgs/msg/Odometry")
TOPICS = {
    "tracked": "/perception/object_recognition/tracking/objects",
    "predicted": "/perception/object_recognition/objects",
    "detected": "/perception/object_recognition/detection/objects",
}
_NEVER = "\n    sec: 9223372036\n    nsec: 854775807"
QOS = (f"- history: 1\n  depth: 1\n  reliability: 1\n  durability: 2\n  deadline:{_NEVER}\n  lifespan:{_NEVER}\n"
       f"  liveliness: 1\n  liveliness_lease_duration:{_NEVER}\n  avoid_ros_namespace_conventions: false")
N_FRAMES = 8
OBJ_SPEED_MPS = 3.0
OBJ_YAW = 0.3


def _humble_db3(path: Path, messages: list[tuple[str, str, int, bytes]], defs: dict[str, str] | None = None) -> Path:
    """A bare .db3 as ROS 2 Humble writes it (schema 3, no message definitions, no metadata.yaml).

    With ``defs`` (msgtype -> .msg text) a schema 4 file instead, defining only those types.
    """
    conn = sqlite3.connect(path)
    topics: dict[str, int] = {}
    cols = ", type_description_hash TEXT NOT NULL" if defs is not None else ""
    conn.executescript(
        "CREATE TABLE schema(schema_version INTEGER PRIMARY KEY, ros_distro TEXT NOT NULL);"
        "CREATE TABLE metadata(id INTEGER PRIMARY KEY, metadata_version INTEGER NOT NULL, metadata TEXT NOT NULL);"
        "CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT NULL, "
        f"serialization_format TEXT NOT NULL, offered_qos_profiles TEXT NOT NULL{cols});"
        "CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL, timestamp INTEGER NOT NULL, "
        "data BLOB NOT NULL);"
        "CREATE INDEX timestamp_idx ON messages (timestamp ASC);"
    )
    conn.execute("INSERT INTO schema VALUES (?, ?)", (3 if defs is None else 4, "humble" if defs is None else "iron"))
    if defs is not None:
        conn.execute("CREATE TABLE message_definitions(id INTEGER PRIMARY KEY, topic_type TEXT NOT NULL, "
                     "encoding TEXT NOT NULL, encoded_message_definition TEXT NOT NULL, "
                     "type_description_hash TEXT NOT NULL)")
        for name, text in defs.items():
            conn.execute("INSERT INTO message_definitions (topic_type, encoding, encoded_message_definition, "
                         "type_description_hash) VALUES (?, 'ros2msg', ?, '')", (name, text))
    for topic, msgtype, log_ns, data in messages:
        if topic not in topics:
            topics[topic] = len(topics) + 1
            row: tuple[Any, ...] = (topics[topic], topic, msgtype, "cdr", QOS) + (("",) if defs is not None else ())
            conn.execute(f"INSERT INTO topics VALUES ({', '.join('?' * len(row))})", row)
        conn.execute("INSERT INTO messages (topic_id, timestamp, data) VALUES (?, ?, ?)", (topics[topic], log_ns, data))
    conn.commit()
    conn.close()
    return path


def _header(T: Any, t: int, frame: str) -> Any:
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=t // NS, nanosec=t % NS), frame_id=frame)


def _vec(T: Any, x: float = 0.0, y: float = 0.0, z: float = 0.0) -> Any:
    return T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)


def _pose(T: Any, x: float, y: float, yaw: float = 0.0) -> Any:
    return T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)))


def _odometry(T: Any, t: int) -> Any:
    x = SPEED_MPS * (t - T0_NS) / NS
    cov = np.zeros(36)
    return T["nav_msgs/msg/Odometry"](
        header=_header(T, t, "map"), child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=_pose(T, x, 0.0), covariance=cov),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=_vec(T, SPEED_MPS), angular=_vec(T)), covariance=cov))


def _kinematics(T: Any, pkg: str, kind: str, x: float) -> Any:
    """The kinematics of one object at map (x, 2) heading OBJ_YAW, moving OBJ_SPEED_MPS forward (object frame)."""
    cov = np.zeros(36)
    pose = T["geometry_msgs/msg/PoseWithCovariance"](pose=_pose(T, x, 2.0, OBJ_YAW), covariance=cov)
    twist = T["geometry_msgs/msg/TwistWithCovariance"](
        twist=T["geometry_msgs/msg/Twist"](linear=_vec(T, OBJ_SPEED_MPS), angular=_vec(T)), covariance=cov)
    accel = T["geometry_msgs/msg/AccelWithCovariance"](
        accel=T["geometry_msgs/msg/Accel"](linear=_vec(T), angular=_vec(T)), covariance=cov)
    name = f"{pkg}/msg/{kind.capitalize()}ObjectKinematics"
    if kind == "tracked":
        return T[name](pose_with_covariance=pose, twist_with_covariance=twist, acceleration_with_covariance=accel,
                       orientation_availability=2, is_stationary=False)
    if kind == "detected":
        return T[name](pose_with_covariance=pose, has_position_covariance=False, orientation_availability=2,
                       twist_with_covariance=twist, has_twist=True, has_twist_covariance=False)
    path = T[f"{pkg}/msg/PredictedPath"](path=[pose.pose], time_step=T["builtin_interfaces/msg/Duration"](
        sec=0, nanosec=500_000_000), confidence=1.0)
    return T[name](initial_pose_with_covariance=pose, initial_twist_with_covariance=twist,
                   initial_acceleration_with_covariance=accel, predicted_paths=[path])


def _objects(T: Any, pkg: str, kind: str, t: int) -> Any:
    x = 12.0 + SPEED_MPS * (t - T0_NS) / NS
    cls = T[f"{pkg}/msg/ObjectClassification"]
    fields: dict[str, Any] = {
        "existence_probability": 0.9,
        "classification": [cls(label=1, probability=0.7), cls(label=7, probability=0.2)],
        "kinematics": _kinematics(T, pkg, kind, x),
        "shape": T[f"{pkg}/msg/Shape"](type=0, footprint=T["geometry_msgs/msg/Polygon"](points=[]),
                                       dimensions=_vec(T, 4.5, 1.8, 1.5)),
    }
    if kind != "detected":
        fields["object_id"] = T["unique_identifier_msgs/msg/UUID"](uuid=np.arange(16, dtype=np.uint8))
    obj = T[f"{pkg}/msg/{kind.capitalize()}Object"](**fields)
    return T[f"{pkg}/msg/{kind.capitalize()}Objects"](header=_header(T, t, "map"), objects=[obj])


def _messages(pkgs_kinds: list[tuple[str, str]]) -> list[tuple[str, str, int, bytes]]:
    """Odometry, sweeps in base_link and the object lists, serialized with mapcheck's typestore."""
    store = typestore()
    T = store.types
    out = []
    for k in range(N_FRAMES):
        t = T0_NS + k * DT_NS
        out.append((*POSE, t, bytes(store.serialize_cdr(_odometry(T, t), POSE[1]))))
        cloud = encode_pointcloud2(sweep(t, seed=k, frame_id="base_link"), store, _header(T, t, "base_link"))
        out.append((*LIDAR, t, bytes(store.serialize_cdr(cloud, LIDAR[1]))))
        for pkg, kind in pkgs_kinds:
            typ = f"{pkg}/msg/{kind.capitalize()}Objects"
            out.append((TOPICS[kind], typ, t, bytes(store.serialize_cdr(_objects(T, pkg, kind, t), typ))))
    return out


def _replay_and_fuse(path: Path, preset: str = "autoware") -> tuple[Any, list[Any], Any]:
    cfg = Config.default().merged({"logs": {"preset": preset}})
    with open_log(path, cfg) as r:
        frames = list(r.frames(prefetch=False))
        issues = [i.kind for i in r.issues]
        choice = r.roles.choices["tracks"]
    assert "unknown_type" not in issues and "decode_error" not in issues, issues
    fuser = Fuser(config=cfg)
    for f in frames:
        fuser.update(f)
    return choice, frames, fuser.snapshot()


@pytest.mark.parametrize("kind", ["tracked", "predicted", "detected"])
@pytest.mark.parametrize("pkg", PACKAGES)
def test_object_lists_without_definitions_reach_traffic(tmp_path: Path, pkg: str, kind: str) -> None:
    path = _humble_db3(tmp_path / "aw.db3", _messages([(pkg, kind)]))
    assert not (tmp_path / "metadata.yaml").exists()
    choice, frames, grid = _replay_and_fuse(path)
    assert (choice.topic, choice.msgtype) == (TOPICS[kind], f"{pkg}/msg/{kind.capitalize()}Objects")
    assert len(frames) == N_FRAMES and all(f.tracks is not None and f.tracks.n == 1 for f in frames)
    tr = frames[3].tracks
    assert tr.label.tolist() == [1]  # car, the most probable class
    np.testing.assert_allclose(tr.xy_m[0], [12.0 + SPEED_MPS * 0.3, 2.0], atol=1e-9)
    np.testing.assert_allclose(tr.yaw_rad[0], OBJ_YAW, atol=1e-9)
    np.testing.assert_allclose(tr.velocity_mps[0], OBJ_SPEED_MPS * np.array([math.cos(OBJ_YAW), math.sin(OBJ_YAW)]))
    np.testing.assert_allclose(tr.size_m[0], [4.5, 1.8], rtol=1e-6)
    if kind == "detected":  # no ids: each message's objects are new ones
        assert len({int(f.tracks.track_id[0]) for f in frames}) == N_FRAMES
    else:
        assert len({int(f.tracks.track_id[0]) for f in frames}) == 1
    assert grid.valid["tracks"] and not grid.tracks_derived
    assert float(grid.channel("traffic_density").max()) > 0.0


def test_auto_preset_finds_object_lists_too(tmp_path: Path) -> None:
    path = _humble_db3(tmp_path / "aw.db3", _messages([("autoware_auto_perception_msgs", "predicted")]))
    choice, frames, _grid = _replay_and_fuse(path, preset="auto")
    assert choice.topic == TOPICS["predicted"] and frames[0].tracks is not None


def test_tracked_objects_win_over_predicted_and_detected(tmp_path: Path) -> None:
    kinds = [("autoware_perception_msgs", k) for k in ("detected", "predicted", "tracked")]
    path = _humble_db3(tmp_path / "aw.db3", _messages(kinds))
    for preset in ("autoware", "auto"):
        choice, frames, _grid = _replay_and_fuse(path, preset)
        assert choice.topic == TOPICS["tracked"], preset
        assert len({int(f.tracks.track_id[0]) for f in frames}) == 1


def test_log_defining_only_some_types_gets_the_autoware_ones(tmp_path: Path) -> None:
    """A schema 4 file that defines Odometry and PointCloud2 but not the object list: mapcheck's fill the gap."""
    store = typestore()
    defs = {name: store.generate_msgdef(name, ros_version=2)[0] for name in (POSE[1], LIDAR[1])}
    path = _humble_db3(tmp_path / "aw.db3", _messages([("autoware_perception_msgs", "tracked")]), defs)
    choice, frames, grid = _replay_and_fuse(path)
    assert choice.topic == TOPICS["tracked"] and all(f.tracks is not None and f.tracks.n == 1 for f in frames)
    assert grid.valid["tracks"] and not grid.tracks_derived


def test_definitions_cover_both_packages() -> None:
    texts = message_texts()
    names = ("TrackedObjects", "TrackedObject", "TrackedObjectKinematics", "DetectedObjects", "DetectedObject",
             "DetectedObjectKinematics", "PredictedObjects", "PredictedObject", "PredictedObjectKinematics",
             "PredictedPath", "ObjectClassification", "Shape")
    for pkg in PACKAGES:
        for name in names:
            assert f"{pkg}/msg/{name}" in texts
            assert f"{pkg}/msg/{name}" in typestore().fielddefs
    fields = {pkg: [f[0] for f in typestore().fielddefs[f"{pkg}/msg/TrackedObjectKinematics"][1]] for pkg in PACKAGES}
    assert fields["autoware_perception_msgs"][3] == "orientation_availability"  # after the acceleration
    assert fields["autoware_auto_perception_msgs"][1] == "orientation_availability"  # right after the pose
    assert [object_list_kind(t) for t in OBJECT_LIST_TYPES] == ["tracked"] * 2 + ["predicted"] * 2 + ["detected"] * 2
    assert object_list_kind("mapcheck_msgs/msg/TrackedObjectArray") is None
