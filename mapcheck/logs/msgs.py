"""Message types mapcheck reads and the simulator writes, registered in one rosbags typestore.

Standard ROS 2 types come from rosbags' Humble store; mapcheck's own tracked-object type is defined here
and embedded in every log the simulator writes, so rosbags' AnyReader reads it without set-up. The Autoware
perception messages (``autoware_msgs``) are added too, for logs that embed no definitions.
"""

from __future__ import annotations

from functools import cache
from typing import Any

from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from mapcheck.logs.autoware_msgs import autoware_types

TRACKED_OBJECT_MSG = """\
uint64 id
uint8 label
geometry_msgs/Pose pose
geometry_msgs/Vector3 velocity
geometry_msgs/Vector3 size
"""

TRACKED_OBJECT_ARRAY_MSG = """\
std_msgs/Header header
mapcheck_msgs/msg/TrackedObject[] objects
"""

CUSTOM_MSGS: dict[str, str] = {
    "mapcheck_msgs/msg/TrackedObject": TRACKED_OBJECT_MSG,
    "mapcheck_msgs/msg/TrackedObjectArray": TRACKED_OBJECT_ARRAY_MSG,
}

# Topics the simulator writes (the "mapcheck" preset).
SIM_TOPICS: dict[str, tuple[str, str]] = {
    "lidar": ("/sensing/lidar/points", "sensor_msgs/msg/PointCloud2"),
    "pose": ("/localization/odometry", "nav_msgs/msg/Odometry"),
    "tf": ("/tf", "tf2_msgs/msg/TFMessage"),
    "tf_static": ("/tf_static", "tf2_msgs/msg/TFMessage"),
    "gnss": ("/sensing/gnss/fix", "sensor_msgs/msg/NavSatFix"),
    "tracks": ("/perception/tracked_objects", "mapcheck_msgs/msg/TrackedObjectArray"),
    "markings": ("/perception/ground/markings", "nav_msgs/msg/OccupancyGrid"),
    "semantics": ("/perception/ground/semantics", "nav_msgs/msg/OccupancyGrid"),
}


@cache
def typestore() -> Any:
    """The ROS 2 Humble typestore with mapcheck's own and the Autoware perception message types added."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    types: dict[str, Any] = autoware_types(set(store.fielddefs))
    for name, text in CUSTOM_MSGS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store
