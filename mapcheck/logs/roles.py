"""Which topic feeds which input: config keys, presets and auto-detection by message type.

Roles: lidar, pose, gnss, tracks, markings, semantics (plus the fixed /tf and /tf_static). A topic set in
config (``[logs] lidar_topic`` ...) always wins; otherwise ``logs.preset`` picks "mapcheck" (the simulator's
topics), "autoware", or "auto": a preset's topic when present with the right type, else the one topic of the
role's type; several candidates leave the role unresolved with the candidates named. A preset may name several
topics for a role (Autoware's tracked, predicted and detected objects), tried in order; for pose and tracks a
more preferred type wins over the others (tracked over predicted over detected objects).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from mapcheck.config import Config
from mapcheck.errors import ConfigError, LogError
from mapcheck.logs.autoware_msgs import OBJECT_LIST_TYPES
from mapcheck.logs.cameras import CameraTopics, find_cameras
from mapcheck.logs.msgs import SIM_TOPICS

ODOMETRY = "nav_msgs/msg/Odometry"
POSE_COV = "geometry_msgs/msg/PoseWithCovarianceStamped"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
NAVSATFIX = "sensor_msgs/msg/NavSatFix"
POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
TFMESSAGE = "tf2_msgs/msg/TFMessage"
OCCUPANCY_GRID = "nav_msgs/msg/OccupancyGrid"
MAPCHECK_TRACKS = "mapcheck_msgs/msg/TrackedObjectArray"
AUTOWARE_TRACKS = "autoware_perception_msgs/msg/TrackedObjects"

ROLE_TYPES: dict[str, tuple[str, ...]] = {
    "lidar": (POINTCLOUD2,),
    "pose": (ODOMETRY, POSE_COV, POSE_STAMPED),  # in order of preference; TFMessage/NavSatFix by config or fallback
    "gnss": (NAVSATFIX,),
    "tracks": (MAPCHECK_TRACKS, *OBJECT_LIST_TYPES),  # in order of preference
    "markings": (OCCUPANCY_GRID,),
    "semantics": (OCCUPANCY_GRID,),
}
ROLES: tuple[str, ...] = tuple(ROLE_TYPES)
POSE_KINDS: dict[str, str] = {ODOMETRY: "odometry", POSE_COV: "pose", POSE_STAMPED: "pose", TFMESSAGE: "tf",
                              NAVSATFIX: "gnss"}

PRESETS: dict[str, dict[str, str]] = {
    "mapcheck": {role: SIM_TOPICS[role][0] for role in ROLES},
    "autoware": {
        "lidar": "/sensing/lidar/concatenated/pointcloud",
        "pose": "/localization/kinematic_state",
        "gnss": "/sensing/gnss/ublox/nav_sat_fix",
        "tracks": "/perception/object_recognition/tracking/objects",
    },
}
# More topics a preset tries for a role after the one in PRESETS, in order.
PRESET_ALTERNATIVES: dict[str, dict[str, tuple[str, ...]]] = {
    "autoware": {
        "tracks": (
            "/perception/object_recognition/tracks",  # TrackedObjects under a shorter name
            "/perception/object_recognition/objects",  # PredictedObjects
            "/perception/object_recognition/detection/objects",  # DetectedObjects
        ),
    },
}
PRESET_NAMES: tuple[str, ...] = ("auto", *PRESETS)
TF_TOPIC, TF_STATIC_TOPIC = "/tf", "/tf_static"


@dataclass(frozen=True)
class RoleChoice:
    """The topic chosen for one role (``topic`` None when none), how, and why not when unresolved."""

    role: str
    topic: str | None
    msgtype: str | None
    how: str  # config | preset:<name> | auto | tf | none
    candidates: tuple[str, ...] = ()
    problem: str | None = None


@dataclass(frozen=True)
class Roles:
    """All role choices for one log."""

    choices: dict[str, RoleChoice] = field(default_factory=dict)
    preset: str = "auto"
    cameras: tuple[CameraTopics, ...] = ()  # image topics with their CameraInfo (logs/cameras.py)

    def topic(self, role: str) -> str | None:
        """The topic of a role, or None."""
        c = self.choices.get(role)
        return None if c is None else c.topic

    def require(self, role: str, where: str) -> RoleChoice:
        """The choice for a role; a LogError naming the role, the missing topic and the presets when unresolved."""
        c = self.choices[role]
        if c.topic is not None:
            return c
        key = "ground_topic" if role in ("markings", "semantics") else f"{role}_topic"
        presets = ", ".join(f"{name} ({PRESETS[name].get(role, '-')})" for name in PRESETS)
        raise LogError(
            f"no {role} topic: {c.problem or 'none found'}",
            where=where,
            hint=f"set [logs] {key} in a config file (--config), or logs.preset to one of auto, {presets}",
        )

    def to_dict(self) -> dict[str, object]:
        """JSON-ready form."""
        return {
            "preset": self.preset,
            **{
                r: {"topic": c.topic, "type": c.msgtype, "how": c.how, "candidates": list(c.candidates),
                    "problem": c.problem}
                for r, c in self.choices.items()
            },
        }


def _ground_config(value: str) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in (x.strip() for x in value.split(",")):
        if not item:
            continue
        if "=" in item:
            name, topic = (s.strip() for s in item.split("=", 1))
        else:
            topic = item
            name = "semantics" if "semantic" in item.lower() else "markings"
        if name not in ("markings", "semantics"):
            raise ConfigError(f"logs.ground_topic layer {name!r} unknown", hint="use markings=TOPIC,semantics=TOPIC")
        out[name] = topic
    return out


def preset_topics(preset: str, role: str) -> tuple[str, ...]:
    """The topics a preset names for a role, in the order they are tried."""
    first = PRESETS[preset].get(role)
    return (*((first,) if first else ()), *PRESET_ALTERNATIVES.get(preset, {}).get(role, ()))


def _preset_choice(preset: str, role: str, types: Mapping[str, str], taken: set[str], how: str) -> RoleChoice | None:
    """The first topic of a preset for a role that is in the log with a type of the role (and not taken)."""
    for t in preset_topics(preset, role):
        if t in types and types[t] in ROLE_TYPES[role] and t not in taken:
            return RoleChoice(role, t, types[t], how)
    return None


def _by_type(role: str, pool: list[str], types: Mapping[str, str]) -> RoleChoice | None:
    """The one topic of the most preferred type in ``pool``; an ambiguous choice when that type has several."""
    for typ in ROLE_TYPES[role]:
        same = [t for t in pool if types[t] == typ]
        if len(same) == 1:
            return RoleChoice(role, same[0], typ, "auto")
        if len(same) > 1:
            return RoleChoice(role, None, None, "none", tuple(same),
                              f"ambiguous: {len(same)} {typ} topics ({', '.join(same)})")
    return None


def _configured(cfg: Config) -> dict[str, str]:
    out = {r: str(cfg.get("logs", f"{r}_topic")) for r in ("lidar", "pose", "gnss", "tracks")}
    out.update(_ground_config(str(cfg.get("logs", "ground_topic"))))
    return {k: v for k, v in out.items() if v}


def _auto(role: str, types: Mapping[str, str], taken: set[str]) -> RoleChoice:
    wanted = ROLE_TYPES[role]
    for name in PRESETS:  # a known preset topic of the right type
        found = _preset_choice(name, role, types, taken, f"auto (preset {name})")
        if found is not None:
            return found
    pool = [t for t in sorted(types) if types[t] in wanted and t not in taken]
    if role in ("markings", "semantics"):
        pool = [t for t in pool if role[:-1] in t.lower()]  # layers are told apart by topic name
    if role == "tracks" and pool:  # every pool topic has a role type: _by_type chooses or names them
        return _by_type(role, pool, types) or RoleChoice(role, None, None, "none")
    if role == "pose":
        by_type = _by_type(role, pool, types)
        if by_type is not None:
            return by_type
        if TF_TOPIC in types:
            return RoleChoice(role, TF_TOPIC, TFMESSAGE, "auto (tf chain)")
        gnss = [t for t in sorted(types) if types[t] == NAVSATFIX]
        if len(gnss) == 1:
            return RoleChoice(role, gnss[0], NAVSATFIX, "auto (gnss)")
        return RoleChoice(role, None, None, "none", tuple(gnss),
                          "no Odometry, PoseStamped, PoseWithCovarianceStamped, /tf or single NavSatFix topic")
    if len(pool) == 1:
        return RoleChoice(role, pool[0], types[pool[0]], "auto")
    if len(pool) > 1:
        return RoleChoice(role, None, None, "none", tuple(pool), f"ambiguous: {', '.join(pool)}")
    return RoleChoice(role, None, None, "none", (), f"no {' or '.join(wanted)} topic in the log")


def _no_preset_topic(preset: str, role: str, types: Mapping[str, str]) -> RoleChoice:
    """The unresolved choice of a role whose preset topics are all absent or of another type."""
    topics = preset_topics(preset, role)
    if not topics:
        return RoleChoice(role, None, None, "none", (), f"preset {preset} has no {role} topic")
    def why(t: str) -> str:
        return "not in the log" if t not in types else f"of type {types[t]}"

    if len(topics) == 1:
        return RoleChoice(role, None, None, "none", (), f"topic {topics[0]} of preset {preset} is {why(topics[0])}")
    whys = "; ".join(f"{t} is {why(t)}" for t in topics)
    return RoleChoice(role, None, None, "none", (), f"no topic of preset {preset}: {whys}")


def resolve_roles(types: Mapping[str, str], cfg: Config) -> Roles:
    """Choose a topic per role from ``types`` (topic -> msgtype) and the [logs] config."""
    preset = str(cfg.get("logs", "preset"))
    if preset not in PRESET_NAMES:
        raise ConfigError(f"unknown logs.preset {preset!r}", hint=f"use one of {', '.join(PRESET_NAMES)}")
    configured = _configured(cfg)
    choices: dict[str, RoleChoice] = {}
    taken: set[str] = set(configured.values())
    for role in ROLES:
        if role in configured:
            t = configured[role]
            allowed = ROLE_TYPES[role] + ((TFMESSAGE, NAVSATFIX) if role == "pose" else ())
            if t not in types:
                choices[role] = RoleChoice(role, None, None, "none", (), f"configured topic {t} is not in the log")
            elif types[t] not in allowed:
                choices[role] = RoleChoice(role, None, None, "none", (),
                                           f"configured topic {t} has type {types[t]}, expected {' or '.join(allowed)}")
            else:
                choices[role] = RoleChoice(role, t, types[t], "config")
        elif preset != "auto":
            choices[role] = _preset_choice(preset, role, types, set(), f"preset:{preset}") or _no_preset_topic(
                preset, role, types)
        else:
            choices[role] = _auto(role, types, taken)
        if choices[role].topic:
            taken.add(str(choices[role].topic))
    return Roles(choices, preset, find_cameras(types, preset))
