"""LogWriter: frames -> a drive log (mcap, sqlite3 or ROS 1 bag) that rosbags' AnyReader reads with no set-up.

Message definitions are embedded (mcap schemas, the sqlite3 ``message_definitions`` table, ROS 1 connection
records). The log is written into a temp path beside the target and renamed on close; an exception inside the
``with`` block leaves nothing behind. Path rules: ``fmt="mcap"`` and a ``.mcap`` path give one self-contained
file, any other path a rosbag2 folder (metadata.yaml + file); the same for ``sqlite3`` and ``.db3``; ``ros1``
writes one bag file at ``path``. Log time of each message is its stamp. MCAP chunks get their
``uncompressed_crc`` (rosbags leaves it 0), so readers can tell damaged chunks.
"""

from __future__ import annotations

import math
import os
import shutil
import struct
import tempfile
from functools import cache
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from mapcheck.errors import InputError, LogError
from mapcheck.geo import SE3
from mapcheck.logs.images import CAMERA_INFO, COMPRESSED_IMAGE, IMAGE, CameraModel, autoware_camera_topics
from mapcheck.logs.msgs import CUSTOM_MSGS, SIM_TOPICS, typestore
from mapcheck.logs.pointcloud import encode_pointcloud2
from mapcheck.logs.recover import MCAP_MAGIC, mcap_chunk_crc
from mapcheck.logs.types import GnssFix, GroundLayer, LidarSweep, PoseSample, TrackedObjects

FORMATS: tuple[str, ...] = ("mcap", "sqlite3", "ros1")
_SUFFIX = {"mcap": ".mcap", "sqlite3": ".db3", "ros1": ".bag"}


@cache
def ros1_typestore() -> Any:
    """ROS 1 Noetic typestore with mapcheck's own message types (ROS 1 headers carry ``seq``)."""
    store = get_typestore(Stores.ROS1_NOETIC)
    types: dict[str, Any] = {}
    if "tf2_msgs/msg/TFMessage" not in store.types:
        types.update(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    for name, text in CUSTOM_MSGS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def _split_ns(stamp_ns: int) -> tuple[int, int]:
    return int(stamp_ns) // 1_000_000_000, int(stamp_ns) % 1_000_000_000


class _Builder:
    """Builds messages of one typestore (ROS 1 or ROS 2 flavour)."""

    def __init__(self, store: Any, ros1: bool) -> None:
        self.store = store
        self.t = store.types
        self.ros1 = ros1

    def header(self, stamp_ns: int, frame_id: str) -> Any:
        sec, nsec = _split_ns(stamp_ns)
        stamp = self.t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)
        if self.ros1:
            return self.t["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame_id)
        return self.t["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)

    def pose(self, T: SE3) -> Any:
        p, q = T.translation, T.quat_xyzw
        return self.t["geometry_msgs/msg/Pose"](
            position=self.t["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=float(p[2])),
            orientation=self.t["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
        )

    def vec3(self, x: float, y: float, z: float) -> Any:
        return self.t["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=float(z))

    def tf(self, stamp_ns: int, parent: str, child: str, T: SE3) -> Any:
        p, q = T.translation, T.quat_xyzw
        transform = self.t["geometry_msgs/msg/Transform"](
            translation=self.vec3(*p), rotation=self.t["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])
        )
        stamped = self.t["geometry_msgs/msg/TransformStamped"](
            header=self.header(stamp_ns, parent), child_frame_id=child, transform=transform
        )
        return self.t["tf2_msgs/msg/TFMessage"](transforms=[stamped])

    def odometry(self, pose: PoseSample, frame_id: str, child: str) -> Any:
        v_map = np.zeros(3) if pose.velocity_mps is None else np.asarray(pose.velocity_mps, dtype=np.float64)
        v_base = pose.map_T_base.rotation.T @ v_map  # Odometry twist is in the child frame
        cov = np.zeros(36, dtype=np.float64)
        twist = self.t["geometry_msgs/msg/Twist"](linear=self.vec3(*v_base), angular=self.vec3(0, 0, 0))
        return self.t["nav_msgs/msg/Odometry"](
            header=self.header(pose.stamp_ns, frame_id),
            child_frame_id=child,
            pose=self.t["geometry_msgs/msg/PoseWithCovariance"](pose=self.pose(pose.map_T_base), covariance=cov),
            twist=self.t["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=cov.copy()),
        )

    def navsatfix(self, fix: GnssFix) -> Any:
        status = self.t["sensor_msgs/msg/NavSatStatus"](status=int(fix.status), service=1)
        var = fix.horizontal_std_m**2 if math.isfinite(fix.horizontal_std_m) else 0.0
        cov = np.array([var, 0, 0, 0, var, 0, 0, 0, 4 * var], dtype=np.float64)
        return self.t["sensor_msgs/msg/NavSatFix"](
            header=self.header(fix.stamp_ns, "gnss"),
            status=status,
            latitude=float(fix.lat_deg),
            longitude=float(fix.lon_deg),
            altitude=float(fix.alt_m),
            position_covariance=cov,
            position_covariance_type=2 if var > 0 else 0,
        )

    def tracks(self, tracks: TrackedObjects) -> Any:
        obj_t = self.t["mapcheck_msgs/msg/TrackedObject"]
        objects = []
        for i in range(tracks.n):
            yaw = float(tracks.yaw_rad[i])
            T = SE3.from_quat((float(tracks.xy_m[i, 0]), float(tracks.xy_m[i, 1]), 0.0),
                              (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)))
            objects.append(
                obj_t(
                    id=int(tracks.track_id[i]),
                    label=int(tracks.label[i]),
                    pose=self.pose(T),
                    velocity=self.vec3(tracks.velocity_mps[i, 0], tracks.velocity_mps[i, 1], 0.0),
                    size=self.vec3(tracks.size_m[i, 0], tracks.size_m[i, 1], 1.5),
                )
            )
        return self.t["mapcheck_msgs/msg/TrackedObjectArray"](
            header=self.header(tracks.stamp_ns, tracks.frame_id), objects=objects
        )

    def grid(self, layer: GroundLayer) -> Any:
        values = np.asarray(layer.values, dtype=np.float32)
        seen = np.isfinite(values)
        if layer.name == "markings":
            cells = np.where(seen, np.clip(np.rint(values * 100.0), 0, 100), -1)
        else:
            cells = np.where(seen, np.clip(np.rint(values), 0, 100), -1)
        h, w = values.shape
        sec, nsec = _split_ns(layer.stamp_ns)
        info = self.t["nav_msgs/msg/MapMetaData"](
            map_load_time=self.t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec),
            resolution=float(layer.resolution_m),
            width=int(w),
            height=int(h),
            origin=self.pose(layer.frame_T_grid),
        )
        return self.t["nav_msgs/msg/OccupancyGrid"](
            header=self.header(layer.stamp_ns, layer.frame_id), info=info, data=cells.astype(np.int8).reshape(-1)
        )

    def camera_info(self, stamp_ns: int, frame_id: str, model: CameraModel) -> Any:
        k = np.asarray(model.k, dtype=np.float64)
        p = np.zeros((3, 4))
        p[:, :3] = k
        names = ("D", "K", "R", "P") if self.ros1 else ("d", "k", "r", "p")
        arrays = (np.asarray(model.d, dtype=np.float64), k.ravel(), np.eye(3).ravel(), p.ravel())
        roi = self.t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                         do_rectify=False)
        return self.t["sensor_msgs/msg/CameraInfo"](
            header=self.header(stamp_ns, frame_id), height=int(model.height), width=int(model.width),
            distortion_model=model.distortion, **dict(zip(names, arrays, strict=True)), binning_x=0, binning_y=0,
            roi=roi)

    def compressed(self, stamp_ns: int, frame_id: str, data: bytes, fmt: str) -> Any:
        return self.t["sensor_msgs/msg/CompressedImage"](
            header=self.header(stamp_ns, frame_id), format=fmt, data=np.frombuffer(data, dtype=np.uint8))

    def image(self, stamp_ns: int, frame_id: str, pixels: np.ndarray, encoding: str) -> Any:
        h, w = pixels.shape[:2]
        return self.t["sensor_msgs/msg/Image"](
            header=self.header(stamp_ns, frame_id), height=int(h), width=int(w), encoding=encoding,
            is_bigendian=0, step=int(pixels.strides[0]), data=np.ascontiguousarray(pixels).reshape(-1))


class LogWriter:
    """Write a drive log; use as a context manager (``with LogWriter(path, "mcap") as w: ...``)."""

    def __init__(self, path: Path, fmt: str = "mcap", topics: dict[str, tuple[str, str]] = SIM_TOPICS) -> None:
        if fmt not in FORMATS:
            raise InputError(f"unknown log format {fmt!r}", hint=f"use one of {', '.join(FORMATS)}")
        self.path = Path(path)
        self.fmt = fmt
        self.topics = dict(topics)
        self.single_file = fmt == "ros1" or self.path.suffix == _SUFFIX[fmt]
        self._tmp = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.", suffix=".tmp", dir=self._parent()))
        self._inner = self._tmp / (self.path.stem if self.single_file else self.path.name)
        self._ros1 = fmt == "ros1"
        store = ros1_typestore() if self._ros1 else typestore()
        self._b = _Builder(store, self._ros1)
        self._conns: dict[str, Any] = {}
        self._writer: Any
        if self._ros1:
            self._writer = Writer1(self._tmp / f"{self.path.stem}.bag")
        else:
            plugin = StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3
            self._writer = Writer2(self._inner, version=9, storage_plugin=plugin)
        self._writer.open()
        self._closed = False
        self.counts: dict[str, int] = {}

    def _parent(self) -> Path:
        parent = self.path.parent if str(self.path.parent) else Path(".")
        parent.mkdir(parents=True, exist_ok=True)
        return parent

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def _write(self, role: str, msg: Any, stamp_ns: int) -> None:
        if self._closed:
            raise LogError("LogWriter is closed", where=str(self.path))
        if role not in self.topics:
            raise InputError(f"LogWriter has no topic for role {role!r}", hint=f"known roles: {', '.join(self.topics)}")
        topic, msgtype = self.topics[role]
        conn = self._conns.get(topic)
        store = self._b.store
        if conn is None:
            conn = self._writer.add_connection(topic, msgtype, typestore=store)
            self._conns[topic] = conn
        data = store.serialize_ros1(msg, msgtype) if self._ros1 else store.serialize_cdr(msg, msgtype)
        self._writer.write(conn, int(stamp_ns), data)
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def write_static_tf(self, stamp_ns: int, parent: str, child: str, parent_T_child: SE3) -> None:
        """A /tf_static transform (e.g. base_link -> lidar extrinsic)."""
        self._write("tf_static", self._b.tf(stamp_ns, parent, child, parent_T_child), stamp_ns)

    def write_lidar(self, sweep: LidarSweep) -> None:
        """One PointCloud2 (x, y, z, intensity float32; ring uint16 when present) in ``sweep.frame_id``."""
        msg = encode_pointcloud2(sweep, self._b.store, self._b.header(sweep.stamp_ns, sweep.frame_id))
        self._write("lidar", msg, sweep.stamp_ns)

    def write_pose(self, pose: PoseSample, frame_id: str = "map", child_frame_id: str = "base_link") -> None:
        """Odometry (twist in the child frame) and the same transform on /tf."""
        self._write("pose", self._b.odometry(pose, frame_id, child_frame_id), pose.stamp_ns)
        if "tf" in self.topics:
            self._write("tf", self._b.tf(pose.stamp_ns, frame_id, child_frame_id, pose.map_T_base), pose.stamp_ns)

    def write_gnss(self, fix: GnssFix) -> None:
        """One NavSatFix."""
        self._write("gnss", self._b.navsatfix(fix), fix.stamp_ns)

    def write_tracks(self, tracks: TrackedObjects) -> None:
        """One mapcheck_msgs/msg/TrackedObjectArray (velocity in the header frame, size = length, width, 1.5)."""
        self._write("tracks", self._b.tracks(tracks), tracks.stamp_ns)

    def write_ground(self, layer: GroundLayer) -> None:
        """One OccupancyGrid on the topic of ``layer.name`` (encoding in docs/logs.md)."""
        self._write(layer.name, self._b.grid(layer), layer.stamp_ns)

    def _camera_role(self, kind: str, camera: str, topic: str | None, msgtype: str) -> str:
        """The writer role of one camera's image or camera_info topic (registered on first use)."""
        role = f"{kind}:{camera}"
        if role not in self.topics:
            image_topic, info_topic = autoware_camera_topics(camera)
            if msgtype == IMAGE:
                image_topic = image_topic.removesuffix("/compressed")
            self.topics[role] = (topic or (info_topic if kind == "camera_info" else image_topic), msgtype)
        return role

    def write_camera_info(self, camera: str, stamp_ns: int, frame_id: str, model: CameraModel,
                          topic: str | None = None) -> None:
        """One sensor_msgs/CameraInfo (K, D, R = I, P = [K | 0]) on ``/sensing/camera/<camera>/camera_info``."""
        role = self._camera_role("camera_info", camera, topic, CAMERA_INFO)
        self._write(role, self._b.camera_info(stamp_ns, frame_id, model), stamp_ns)

    def write_compressed_image(self, camera: str, stamp_ns: int, frame_id: str, data: bytes, fmt: str = "jpeg",
                               topic: str | None = None) -> None:
        """One sensor_msgs/CompressedImage on ``/sensing/camera/<camera>/image_rect_color/compressed``."""
        role = self._camera_role("image", camera, topic, COMPRESSED_IMAGE)
        self._write(role, self._b.compressed(stamp_ns, frame_id, data, fmt), stamp_ns)

    def write_image(self, camera: str, stamp_ns: int, frame_id: str, pixels: np.ndarray, encoding: str = "rgb8",
                    topic: str | None = None) -> None:
        """One raw sensor_msgs/Image (pixels already in ``encoding``) on ``.../image_rect_color``."""
        role = self._camera_role("image", camera, topic, IMAGE)
        self._write(role, self._b.image(stamp_ns, frame_id, pixels, encoding), stamp_ns)

    def close(self) -> None:
        """Finish the log and move it into place."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.close()
            if self.fmt == "mcap":
                fill_mcap_crcs(self._inner / f"{self._inner.name}.mcap")
            if self._ros1:
                src = self._tmp / f"{self.path.stem}.bag"
            elif self.single_file:
                src = self._inner / f"{self._inner.name}{_SUFFIX[self.fmt]}"
            else:
                src = self._inner
            _replace(src, self.path)
        finally:
            shutil.rmtree(self._tmp, ignore_errors=True)

    def abort(self) -> None:
        """Drop everything written so far."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.close()
        except Exception:  # noqa: BLE001 - aborting anyway
            pass
        shutil.rmtree(self._tmp, ignore_errors=True)


def fill_mcap_crcs(path: Path) -> int:
    """Set the ``uncompressed_crc`` of every MCAP chunk that has none (0), in place; returns how many were set."""
    done = 0
    with path.open("r+b") as f:
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise LogError(f"not an MCAP file: {path}")
        while len(head := f.read(9)) == 9 and head[0] != 0x02:  # up to the footer
            start = f.tell()
            (size,) = struct.unpack_from("<Q", head, 1)
            if head[0] == 0x06:
                body = f.read(size)
                stored, crc = mcap_chunk_crc(body)
                if stored == 0:
                    f.seek(start + 24)
                    f.write(struct.pack("<I", crc))
                    done += 1
            f.seek(start + size)
    return done


def _replace(src: Path, dst: Path) -> None:
    if src.is_dir() and dst.exists():
        old = dst.with_name(f".{dst.name}.old")
        if old.exists():
            shutil.rmtree(old) if old.is_dir() else old.unlink()
        os.replace(dst, old)
        os.replace(src, dst)
        shutil.rmtree(old, ignore_errors=True) if old.is_dir() else old.unlink(missing_ok=True)
    elif dst.is_dir():
        shutil.rmtree(dst)
        os.replace(src, dst)
    else:
        os.replace(src, dst)
