"""rosbags message objects -> mapcheck values (PoseSample, GnssFix, TrackedObjects, GroundLayer, tf edges).

Frame ids lose a leading "/" (ROS 1 style). Stamps are header stamps in ns; a zero stamp falls back to log time.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mapcheck.errors import GeoError, LogError
from mapcheck.geo import SE3
from mapcheck.logs.types import GnssFix, GroundLayer, PoseSample, TrackedObjects

# autoware_perception_msgs ObjectClassification -> TrackedObjects.LABELS index
_AUTOWARE_LABELS = np.array([0, 1, 2, 3, 2, 4, 4, 5], dtype=np.uint8)  # unknown car truck bus trailer moto bike ped


def frame(name: str) -> str:
    """A frame id without a leading slash."""
    return str(name).lstrip("/")


def stamp_ns(msg: Any, log_ns: int) -> int:
    """Header stamp in ns, or ``log_ns`` when the message has no header or a zero stamp."""
    header = getattr(msg, "header", None)
    if header is None:
        return int(log_ns)
    s = header.stamp
    ns = int(s.sec) * 1_000_000_000 + int(s.nanosec)
    return ns if ns > 0 else int(log_ns)


def se3_from_pose(pose: Any) -> SE3:
    """geometry_msgs/Pose -> SE3 (GeoError on a zero or non-finite quaternion)."""
    p, q = pose.position, pose.orientation
    t = (float(p.x), float(p.y), float(p.z))
    if not all(math.isfinite(v) for v in t):
        raise GeoError(f"non-finite position {t}")
    return SE3.from_quat(t, (float(q.x), float(q.y), float(q.z), float(q.w)))


def se3_from_transform(tf: Any) -> SE3:
    """geometry_msgs/Transform -> SE3."""
    p, q = tf.translation, tf.rotation
    return SE3.from_quat((float(p.x), float(p.y), float(p.z)), (float(q.x), float(q.y), float(q.z), float(q.w)))


def pose_sample(msg: Any, msgtype: str, log_ns: int) -> tuple[PoseSample, str, str]:
    """(PoseSample, frame_id, child_frame_id) from Odometry, PoseStamped or PoseWithCovarianceStamped."""
    t = stamp_ns(msg, log_ns)
    if msgtype.endswith("Odometry"):
        T = se3_from_pose(msg.pose.pose)
        lin = msg.twist.twist.linear
        v_child = np.array([float(lin.x), float(lin.y), float(lin.z)])
        velocity = T.rotation @ v_child if np.all(np.isfinite(v_child)) else None
        return PoseSample(t, T, "odometry", velocity), frame(msg.header.frame_id), frame(msg.child_frame_id)
    if msgtype.endswith("PoseWithCovarianceStamped"):
        return PoseSample(t, se3_from_pose(msg.pose.pose), "pose"), frame(msg.header.frame_id), ""
    if msgtype.endswith("PoseStamped"):
        return PoseSample(t, se3_from_pose(msg.pose), "pose"), frame(msg.header.frame_id), ""
    raise LogError(f"{msgtype} is not a pose message")


def tf_edges(msg: Any, log_ns: int, skip_child: str | None = None) -> list[tuple[str, str, int, SE3]]:
    """(parent, child, stamp_ns, parent_T_child) of each transform in a TFMessage; invalid ones are left out.

    Transforms whose child is ``skip_child`` are not converted (the ego pose edge, when poses come from elsewhere).
    """
    out = []
    for ts in msg.transforms:
        if skip_child is not None and frame(ts.child_frame_id) == skip_child:
            continue
        try:
            T = se3_from_transform(ts.transform)
        except GeoError:
            continue
        out.append((frame(ts.header.frame_id), frame(ts.child_frame_id), stamp_ns(ts, log_ns), T))
    return out


def gnss_fix(msg: Any, log_ns: int) -> GnssFix:
    """NavSatFix -> GnssFix (horizontal std from the covariance when it is given)."""
    cov = np.asarray(msg.position_covariance, dtype=np.float64)
    std = float("nan")
    if int(msg.position_covariance_type) > 0 and cov.size >= 5 and cov[0] >= 0 and cov[4] >= 0:
        std = math.sqrt(0.5 * (cov[0] + cov[4]))
    return GnssFix(
        stamp_ns(msg, log_ns), float(msg.latitude), float(msg.longitude), float(msg.altitude),
        int(msg.status.status), std,
    )


def _yaw(q: Any) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def tracks_mapcheck(msg: Any, log_ns: int) -> TrackedObjects:
    """mapcheck_msgs/TrackedObjectArray -> TrackedObjects (velocity given in the header frame)."""
    objs = list(msg.objects)
    n = len(objs)
    xy = np.array([[o.pose.position.x, o.pose.position.y] for o in objs], dtype=np.float64).reshape(n, 2)
    vel = np.array([[o.velocity.x, o.velocity.y] for o in objs], dtype=np.float64).reshape(n, 2)
    size = np.array([[o.size.x, o.size.y] for o in objs], dtype=np.float64).reshape(n, 2)
    return TrackedObjects(
        stamp_ns(msg, log_ns), frame(msg.header.frame_id) or "map",
        np.array([int(o.id) for o in objs], dtype=np.int64),
        np.array([min(int(o.label), 5) for o in objs], dtype=np.uint8),
        xy, np.array([_yaw(o.pose.orientation) for o in objs], dtype=np.float64), vel, size,
    )


def _object_id(o: Any, stamp: int, k: int, kind: str) -> int:
    """A tracked/predicted object's UUID as int63; a detection (no id) gets one no other message reuses."""
    if kind == "detected":
        return -((stamp // 1_000_000) * 1024 + k + 1)  # by message (ms) and index: not joined across updates
    uuid = bytes(np.asarray(o.object_id.uuid, dtype=np.uint8))
    return int.from_bytes(uuid[:8], "little") & 0x7FFF_FFFF_FFFF_FFFF


def _pose_twist(o: Any, kind: str) -> tuple[Any, Any]:
    """(geometry_msgs/Pose, linear twist or None when unknown) of an object's kinematics."""
    kin = o.kinematics
    if kind == "predicted":
        return kin.initial_pose_with_covariance.pose, kin.initial_twist_with_covariance.twist.linear
    if kind == "detected" and not bool(kin.has_twist):
        return kin.pose_with_covariance.pose, None
    return kin.pose_with_covariance.pose, kin.twist_with_covariance.twist.linear


def tracks_autoware(msg: Any, log_ns: int, kind: str = "tracked") -> TrackedObjects:
    """Autoware Tracked/Predicted/DetectedObjects (either package) -> TrackedObjects.

    ``kind`` is "tracked", "predicted" (the initial kinematics) or "detected" (no ids; velocity NaN without
    ``has_twist``). The twist is in the object frame and is rotated into the header frame.
    """
    objs = list(msg.objects)
    n = len(objs)
    stamp = stamp_ns(msg, log_ns)
    ids, labels, xy, yaw, vel, size = [], [], [], [], [], []
    for k, o in enumerate(objs):
        ids.append(_object_id(o, stamp, k, kind))
        best = max(o.classification, key=lambda c: c.probability, default=None)
        lab = int(best.label) if best is not None else 0
        labels.append(_AUTOWARE_LABELS[lab] if 0 <= lab < len(_AUTOWARE_LABELS) else 0)
        pose, tw = _pose_twist(o, kind)
        h = _yaw(pose.orientation)
        c, s = math.cos(h), math.sin(h)
        xy.append((pose.position.x, pose.position.y))
        yaw.append(h)
        vel.append((math.nan, math.nan) if tw is None else (c * tw.x - s * tw.y, s * tw.x + c * tw.y))
        size.append((o.shape.dimensions.x, o.shape.dimensions.y))
    return TrackedObjects(
        stamp, frame(msg.header.frame_id) or "map", np.array(ids, dtype=np.int64),
        np.array(labels, dtype=np.uint8), np.array(xy, dtype=np.float64).reshape(n, 2),
        np.array(yaw, dtype=np.float64), np.array(vel, dtype=np.float64).reshape(n, 2),
        np.array(size, dtype=np.float64).reshape(n, 2),
    )


def ground_layer(msg: Any, name: str, log_ns: int) -> GroundLayer:
    """nav_msgs/OccupancyGrid -> GroundLayer: markings int8 0..100 -> 0..1, semantics class ids; -1 -> NaN."""
    info = msg.info
    h, w = int(info.height), int(info.width)
    data = np.asarray(msg.data, dtype=np.int8)
    if data.size != h * w:
        raise LogError(f"OccupancyGrid {name} has {data.size} cells, info says {h}x{w}")
    cells = data.reshape(h, w)
    values = cells.astype(np.float32)
    if name == "markings":
        values *= np.float32(0.01)
    values[cells < 0] = np.nan
    return GroundLayer(
        stamp_ns(msg, log_ns), frame(msg.header.frame_id) or "map", name, float(info.resolution),
        se3_from_pose(info.origin), values,
    )
