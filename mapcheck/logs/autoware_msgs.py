"""Autoware perception message definitions (.msg text), for logs that carry none (ROS 2 Humble sqlite3 bags).

Written from the packages' public field lists, for ``autoware_perception_msgs`` (current Autoware) and the older
``autoware_auto_perception_msgs``. The two differ in one place: the older TrackedObjectKinematics has
``orientation_availability`` right after the pose. Constants do not change the wire format; field order does.
``msgs.typestore`` registers these (where rosbags' Humble store lacks a type), so a log without embedded
definitions still decodes its object lists. Relative names (``ObjectClassification``) resolve in the package.
"""

from __future__ import annotations

from typing import Any

from rosbags.typesys import get_types_from_msg

PACKAGES: tuple[str, ...] = ("autoware_perception_msgs", "autoware_auto_perception_msgs")

UUID_MSG = "uint8[16] uuid\n"

OBJECT_CLASSIFICATION_MSG = """\
uint8 UNKNOWN=0
uint8 CAR=1
uint8 TRUCK=2
uint8 BUS=3
uint8 TRAILER=4
uint8 MOTORCYCLE=5
uint8 BICYCLE=6
uint8 PEDESTRIAN=7
uint8 label
float32 probability
"""

SHAPE_MSG = """\
uint8 BOUNDING_BOX=0
uint8 CYLINDER=1
uint8 POLYGON=2
uint8 type
geometry_msgs/Polygon footprint
geometry_msgs/Vector3 dimensions
"""

DETECTED_OBJECT_KINEMATICS_MSG = """\
uint8 UNAVAILABLE=0
uint8 SIGN_UNKNOWN=1
uint8 AVAILABLE=2
geometry_msgs/PoseWithCovariance pose_with_covariance
bool has_position_covariance
uint8 orientation_availability
geometry_msgs/TwistWithCovariance twist_with_covariance
bool has_twist
bool has_twist_covariance
"""

TRACKED_OBJECT_KINEMATICS_MSG = """\
uint8 UNAVAILABLE=0
uint8 SIGN_UNKNOWN=1
uint8 AVAILABLE=2
geometry_msgs/PoseWithCovariance pose_with_covariance
geometry_msgs/TwistWithCovariance twist_with_covariance
geometry_msgs/AccelWithCovariance acceleration_with_covariance
uint8 orientation_availability
bool is_stationary
"""

AUTO_TRACKED_OBJECT_KINEMATICS_MSG = """\
uint8 UNAVAILABLE=0
uint8 SIGN_UNKNOWN=1
uint8 AVAILABLE=2
geometry_msgs/PoseWithCovariance pose_with_covariance
uint8 orientation_availability
geometry_msgs/TwistWithCovariance twist_with_covariance
geometry_msgs/AccelWithCovariance acceleration_with_covariance
bool is_stationary
"""

PREDICTED_PATH_MSG = """\
geometry_msgs/Pose[<=100] path
builtin_interfaces/Duration time_step
float32 confidence
"""

PREDICTED_OBJECT_KINEMATICS_MSG = """\
geometry_msgs/PoseWithCovariance initial_pose_with_covariance
geometry_msgs/TwistWithCovariance initial_twist_with_covariance
geometry_msgs/AccelWithCovariance initial_acceleration_with_covariance
PredictedPath[] predicted_paths
"""

DETECTED_OBJECT_MSG = """\
float32 existence_probability
ObjectClassification[] classification
DetectedObjectKinematics kinematics
Shape shape
"""

TRACKED_OBJECT_MSG = """\
unique_identifier_msgs/UUID object_id
float32 existence_probability
ObjectClassification[] classification
TrackedObjectKinematics kinematics
Shape shape
"""

PREDICTED_OBJECT_MSG = """\
unique_identifier_msgs/UUID object_id
float32 existence_probability
ObjectClassification[] classification
PredictedObjectKinematics kinematics
Shape shape
"""


def _objects_msg(kind: str) -> str:
    return f"std_msgs/Header header\n{kind}Object[] objects\n"


OBJECT_KINDS: tuple[str, ...] = ("Tracked", "Predicted", "Detected")  # in order of preference for the tracks role


def _package_msgs(pkg: str) -> dict[str, str]:
    auto = pkg.startswith("autoware_auto")
    tracked_kin = AUTO_TRACKED_OBJECT_KINEMATICS_MSG if auto else TRACKED_OBJECT_KINEMATICS_MSG
    texts = {
        "ObjectClassification": OBJECT_CLASSIFICATION_MSG,
        "Shape": SHAPE_MSG,
        "DetectedObjectKinematics": DETECTED_OBJECT_KINEMATICS_MSG,
        "TrackedObjectKinematics": tracked_kin,
        "PredictedPath": PREDICTED_PATH_MSG,
        "PredictedObjectKinematics": PREDICTED_OBJECT_KINEMATICS_MSG,
        "DetectedObject": DETECTED_OBJECT_MSG,
        "TrackedObject": TRACKED_OBJECT_MSG,
        "PredictedObject": PREDICTED_OBJECT_MSG,
        **{f"{kind}Objects": _objects_msg(kind) for kind in OBJECT_KINDS},
    }
    return {f"{pkg}/msg/{name}": text for name, text in texts.items()}


def message_texts() -> dict[str, str]:
    """Full type name -> .msg text of every Autoware perception message mapcheck defines (both packages)."""
    out = {"unique_identifier_msgs/msg/UUID": UUID_MSG}
    for pkg in PACKAGES:
        out.update(_package_msgs(pkg))
    return out


# Object-list types of both packages, in order of preference (tracked, predicted, detected; current package first).
OBJECT_LIST_TYPES: tuple[str, ...] = tuple(f"{pkg}/msg/{kind}Objects" for kind in OBJECT_KINDS for pkg in PACKAGES)


def object_list_kind(msgtype: str) -> str | None:
    """"tracked", "predicted" or "detected" for an Autoware object-list type, else None."""
    for kind in OBJECT_KINDS:
        if msgtype in (f"{pkg}/msg/{kind}Objects" for pkg in PACKAGES):
            return kind.lower()
    return None


def autoware_types(known: set[str] | frozenset[str] = frozenset()) -> dict[str, Any]:
    """The rosbags field definitions of the messages above, leaving out the type names in ``known``."""
    types: dict[str, Any] = {}
    for name, text in message_texts().items():
        if name not in known:
            types.update(get_types_from_msg(text, name))
    return types
