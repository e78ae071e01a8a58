"""Streaming replay of a drive log: ``open_log(paths, config) -> LogReplay``; ``frames()`` yields SensorFrames.

Messages are read once, merged by log time across the files of a split log. Each lidar sweep waits (at most
``logs.lookahead_s`` of log time) for the first pose sample at or after its stamp, is then interpolated between
the samples around it and emitted with the latest tracks and ground layers at or before its stamp. Only poses
inside a short window, the waiting sweeps and the latest tracks/layers are held: memory is flat in log length.
Gaps, jumps, out-of-order stamps and broken files become ``ReplayIssue``s; affected sweeps are skipped.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

from mapcheck.config import Config
from mapcheck.errors import ConfigError, LogError
from mapcheck.geo import SE3, MapFrame
from mapcheck.logs import adapters, framing
from mapcheck.logs import prefetch as pf
from mapcheck.logs.autoware_msgs import object_list_kind
from mapcheck.logs.cameras import camera_facts, stream_roles
from mapcheck.logs.issues import IssueLog, ReplayIssue
from mapcheck.logs.pointcloud import decode_pointcloud2
from mapcheck.logs.posefeed import PoseFeed
from mapcheck.logs.poses import PoseTrack, TfTree
from mapcheck.logs.reader import Source, merged_messages, open_sources
from mapcheck.logs.roles import POSE_KINDS, TF_STATIC_TOPIC, TF_TOPIC, Roles, resolve_roles
from mapcheck.logs.types import GroundLayer, LidarSweep, PoseSample, SensorFrame, TrackedObjects


def parse_extrinsic(text: str) -> SE3 | None:
    """``"x,y,z,roll_deg,pitch_deg,yaw_deg"`` (base_link -> lidar) -> SE3; "" -> None."""
    if not text.strip():
        return None
    try:
        x, y, z, r, p, w = (float(v) for v in text.split(","))
    except ValueError as exc:
        raise ConfigError(f"logs.lidar_extrinsic {text!r} is not 6 numbers",
                          hint="use x,y,z,roll_deg,pitch_deg,yaw_deg") from exc
    cr, sr, cp, sp, cy, sy = (f(math.radians(a)) for a in (r, p, w) for f in (math.cos, math.sin))
    R = [[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
         [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
         [-sp, cp * sr, cp * cr]]
    return SE3(R, [x, y, z])  # type: ignore[arg-type]


class LogReplay:
    """A drive log opened for replay (use as a context manager or call ``close``)."""

    def __init__(self, paths: Sequence[str | Path], config: Config | None = None,
                 map_frame: MapFrame | None = None) -> None:
        self.config = config or Config.default()
        g = self.config.get
        self.max_gap_ns = int(float(g("logs", "max_gap_s")) * 1e9)
        self.max_jump_m = float(g("logs", "max_pose_jump_m"))
        self.lookahead_ns = int(float(g("logs", "lookahead_s")) * 1e9)
        self.dynamic_tf_needed = True  # set False by the framer once /tf can no longer change any output
        self.map_frame_id = str(g("logs", "map_frame"))
        self.base_frame_id = str(g("logs", "base_frame"))
        self.config_extrinsic = parse_extrinsic(str(g("logs", "lidar_extrinsic")))
        self.map_frame = map_frame
        self._open_issues = IssueLog()
        self.run_issues = IssueLog()
        self.stats: dict[str, int] = {}  # buffer peaks of the last frames() run: pending_sweeps, pose_samples
        self.sources: list[Source] = open_sources(paths, self._open_issues)
        self.paths = [s.path for s in self.sources]
        self.where = ", ".join(str(p) for p in self.paths)
        self.types: dict[str, str] = {}
        self.counts: dict[str, int] = {}
        for s in self.sources:
            for topic, tc in s.topics.items():
                self.types.setdefault(topic, tc.msgtype)
                self.counts[topic] = self.counts.get(topic, 0) + tc.count
        self.start_ns = min(s.start_ns for s in self.sources)
        self.end_ns = max(s.end_ns for s in self.sources)
        self.roles: Roles = resolve_roles(self.types, self.config)
        for role, choice in self.roles.choices.items():
            if choice.topic and choice.msgtype and not any(s.has_type(choice.msgtype) for s in self.sources):
                self._open_issues.add(ReplayIssue(
                    "unknown_type", "error", f"{choice.topic}: type {choice.msgtype} has no definition in the log "
                    f"or mapcheck's typestore; the {role} role is not used", topic=choice.topic))
                self.roles.choices[role] = dataclasses.replace(choice, topic=None, how="none",
                                                               problem=f"type {choice.msgtype} unknown")
        pose = self.roles.choices["pose"]
        self.pose_kind = POSE_KINDS.get(pose.msgtype or "", "none")

    # ---- bookkeeping ---------------------------------------------------------------------------------------
    @property
    def issues(self) -> list[ReplayIssue]:
        """Issues found on opening and in the last ``frames``/``iter_poses``/``check`` run."""
        return self._open_issues.items + self.run_issues.items

    @property
    def duration_s(self) -> float:
        """Log-time span of all messages."""
        return max(0, self.end_ns - self.start_ns) / 1e9

    def __enter__(self) -> LogReplay:
        return self

    def __exit__(self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        """Close all files."""
        for s in self.sources:
            s.close()

    def deserialize(self, src: Source, raw: Any, msgtype: str, topic: str, log_ns: int) -> Any:
        """A raw message decoded, or None (with a ``decode_error`` issue) when it cannot be."""
        try:
            return src.deserialize(raw, msgtype)
        except Exception as exc:  # noqa: BLE001 - one bad message must not end the replay
            self.run_issues.add(ReplayIssue("decode_error", "warning", f"{topic}: message at log time "
                                             f"{log_ns / 1e9:.3f} s cannot be deserialized ({exc})", topic=topic,
                                             stamp_ns=log_ns, source=str(src.path)))
            return None

    # ---- poses ---------------------------------------------------------------------------------------------
    def _need_pose(self) -> None:
        self.roles.require("pose", self.where)

    def stream(self, roles: Sequence[str], start_log_ns: int | None = None) -> Iterator[tuple[str, Any, str, int]]:
        """(role, message, msgtype, log_ns) for the given roles plus tf/tf_static, from ``start_log_ns`` on."""
        topic_role: dict[str, str] = {}
        for role in roles:
            if role == "cameras":
                for cam_topic, cam_role in stream_roles(self.roles.cameras).items():
                    topic_role.setdefault(cam_topic, cam_role)
                continue
            t = self.roles.topic(role)
            if role == "pose" and self.pose_kind == "tf":
                continue  # the /tf topic itself carries the pose
            if t:
                topic_role.setdefault(t, role)
        for t, role in ((TF_TOPIC, "tf"), (TF_STATIC_TOPIC, "tf_static")):
            if t in self.types:
                topic_role.setdefault(t, role)
        static = {TF_STATIC_TOPIC} if start_log_ns is not None and TF_STATIC_TOPIC in topic_role else set()
        if static:  # latched extrinsics are read from the start, everything else from start_log_ns
            for log_ns, topic, msgtype, raw, src in merged_messages(self.sources, static, self.run_issues):
                msg = self.deserialize(src, raw, msgtype, topic, log_ns)
                if msg is not None:
                    yield "tf_static", msg, msgtype, log_ns
        wanted = set(topic_role) - static
        for log_ns, topic, msgtype, raw, src in merged_messages(self.sources, wanted, self.run_issues, start_log_ns):
            role = topic_role[topic]
            if role == "tf" and not self.dynamic_tf_needed:
                continue
            if role == "lidar":
                yield role, (src, raw), msgtype, log_ns  # deserialized lazily by the caller
                continue
            msg = self.deserialize(src, raw, msgtype, topic, log_ns)
            if msg is not None:
                yield role, msg, msgtype, log_ns

    def pose_step(self, role: str, msg: Any, msgtype: str, log_ns: int, tree: TfTree, feed: PoseFeed,
                   track: PoseTrack) -> list[PoseSample]:
        """Handle a pose/tf message; returns the samples the track accepted."""
        samples: list[PoseSample] = []
        try:
            if role in ("tf", "tf_static"):
                skip = None if self.pose_kind == "tf" or role == "tf_static" else self.base_frame_id
                for parent, child, stamp, T in adapters.tf_edges(msg, log_ns, skip):
                    tree.add(parent, child, stamp, T, role == "tf_static")
                    if role == "tf":
                        samples += feed.tf_update(child, stamp)
            elif role == "pose":
                samples = feed.feed(msg, msgtype, log_ns)
        except Exception as exc:  # noqa: BLE001 - GeoError, bad fields: drop the sample
            self.run_issues.warn("invalid_pose", f"{self.roles.topic('pose')}: pose at log time "
                                  f"{log_ns / 1e9:.3f} s dropped ({exc})", topic=self.roles.topic("pose"))
            return []
        return [s for s in samples if track.add(s)]

    def new_track(self) -> PoseTrack:
        """A pose track with the log's gap and jump limits, reporting into this run's issues."""
        window = max(10 * 10**9, 4 * self.lookahead_ns, 4 * self.max_gap_ns)
        return PoseTrack(self.max_gap_ns, self.max_jump_m, window, self.run_issues, self.roles.topic("pose") or "")

    def iter_poses(self, start_ns: int | None = None, end_ns: int | None = None) -> Iterator[PoseSample]:
        """Every accepted pose sample (map_T_base) in stamp order; works on logs without lidar."""
        self._need_pose()
        self.run_issues = IssueLog()
        if self.pose_kind == "gnss":
            self.run_issues.add(ReplayIssue("gnss_pose", "info", "poses come from GNSS fixes (heading from motion)",
                                             topic=self.roles.topic("pose")))
        tree, track = TfTree(), self.new_track()
        feed = PoseFeed(self, tree, self.run_issues)
        lo, hi = start_ns if start_ns is not None else -(2**63), end_ns if end_ns is not None else 2**63
        for role, msg, msgtype, log_ns in self.stream(["pose"]):
            for s in self.pose_step(role, msg, msgtype, log_ns, tree, feed, track):
                if lo <= s.stamp_ns <= hi:
                    yield s
        for s in feed.flush():
            if track.add(s) and lo <= s.stamp_ns <= hi:
                yield s

    # ---- frames --------------------------------------------------------------------------------------------
    def sweeps(self, start_ns: int | None = None, end_ns: int | None = None) -> Iterator[LidarSweep]:
        """Decoded lidar sweeps with no pose alignment (for inspection and benchmarks)."""
        lidar = self.roles.require("lidar", self.where)
        self.run_issues = IssueLog()
        for log_ns, topic, msgtype, raw, src in merged_messages(self.sources, {str(lidar.topic)}, self.run_issues):
            msg = self.deserialize(src, raw, msgtype, topic, log_ns)
            if msg is None:
                continue
            stamp = adapters.stamp_ns(msg, log_ns)
            if (start_ns is not None and stamp < start_ns) or (end_ns is not None and stamp > end_ns):
                continue
            try:
                yield decode_pointcloud2(msg, stamp)
            except LogError as exc:
                self.run_issues.warn("decode_error", f"{topic}: sweep at {stamp / 1e9:.3f} s: {exc.message}",
                                      topic=topic, stamp_ns=stamp, skipped_frames=1)

    def frames(self, start_ns: int | None = None, end_ns: int | None = None,
               prefetch: bool | None = None,
               prepare: Callable[[SensorFrame], SensorFrame] | None = None) -> Iterator[SensorFrame]:
        """Time-aligned SensorFrames, one per usable lidar sweep with stamp in [start_ns, end_ns].

        ``prefetch`` (default: config ``logs.prefetch``) replays in a second process where one can be forked
        (:mod:`mapcheck.logs.prefetch`); the frames and issues are the same either way. ``prepare`` is the
        consumer's stateless per-frame work (e.g. ``Fuser.prepare_frame``): that process runs it on the frames
        it sends while the consumer is behind, and the consumer does it for the rest (in-process, for all).
        """
        self.roles.require("lidar", self.where)
        self._need_pose()
        self.run_issues = IssueLog()
        if prefetch is None:
            prefetch = bool(self.config.get("logs", "prefetch"))
        if prefetch and pf.available():
            yield from pf.prefetch_frames(self, start_ns, end_ns, prepare)
            return
        self.dynamic_tf_needed = True
        yield from framing.run_frames(self, start_ns, end_ns, decode=True)

    def check(self) -> dict[str, int]:
        """Run the timing and pose checks of ``frames`` without decoding clouds; counts of usable/skipped sweeps."""
        self.run_issues = IssueLog()
        if self.roles.topic("lidar") is None:
            n = sum(1 for _ in self.iter_poses()) if self.roles.topic("pose") else 0
            return {"frames": 0, "skipped": 0, "poses": n}
        if self.roles.topic("pose") is None:
            return {"frames": 0, "skipped": self.counts.get(str(self.roles.topic("lidar")), 0), "poses": 0}
        self.dynamic_tf_needed = True
        n = sum(1 for _ in framing.run_frames(self, None, None, decode=False))
        return {"frames": n, "skipped": self.run_issues.skipped_frames, "poses": -1}

    def summary(self) -> dict[str, Any]:
        """JSON-ready facts: files, topics (type, count, rate), duration, roles chosen and issues."""
        dur = self.duration_s
        return {
            "files": [{"path": str(s.path), "format": s.fmt, "salvaged": s.salvaged} for s in self.sources],
            "start_ns": self.start_ns,
            "end_ns": self.end_ns,
            "duration_s": dur,
            "topics": {
                t: {"type": self.types[t], "count": self.counts[t],
                    "rate_hz": (self.counts[t] / dur) if dur > 0 else 0.0}
                for t in sorted(self.types)
            },
            "roles": self.roles.to_dict(),
            "pose_source": self.pose_kind,
            "issues": [i.to_dict() for i in self.issues],
            "issue_counts": {**self._open_issues.summary()["counts"], **self.run_issues.summary()["counts"]},
        }

    def camera_summary(self) -> list[dict[str, Any]]:
        """Per camera: topics, image count and rate, size and calibration (its first CameraInfo, /tf_static)."""
        cams = self.roles.cameras
        want = {c.image_topic for c in cams} | {c.info_topic for c in cams if c.info_topic}
        if TF_STATIC_TOPIC in self.types and want:
            want.add(TF_STATIC_TOPIC)
        tree, first, issues = TfTree(), dict[str, Any](), IssueLog()
        for log_ns, topic, msgtype, raw, src in merged_messages(self.sources, want, issues):
            if topic in first and topic != TF_STATIC_TOPIC:
                continue
            msg = self.deserialize(src, raw, msgtype, topic, log_ns)
            if topic == TF_STATIC_TOPIC and msg is not None:
                for parent, child, stamp, T in adapters.tf_edges(msg, log_ns):
                    tree.add(parent, child, stamp, T, True)
                continue
            first[topic] = (msg, msgtype)
            if len(first) == len(want - {TF_STATIC_TOPIC}):
                break
        dur = self.duration_s
        return [camera_facts(c, first, tree, self.base_frame_id, self.counts.get(c.image_topic, 0), dur)
                for c in cams]

    # ---- helpers used by framing ---------------------------------------------------------------------------
    def decode_tracks(self, msg: Any, msgtype: str, log_ns: int) -> TrackedObjects:
        """A tracks message -> TrackedObjects (mapcheck's own, or an Autoware object list of either package)."""
        kind = object_list_kind(msgtype)
        if kind is not None:
            return adapters.tracks_autoware(msg, log_ns, kind)
        return adapters.tracks_mapcheck(msg, log_ns)

    def decode_ground(self, msg: Any, name: str, log_ns: int) -> GroundLayer:
        """A ground-layer message -> GroundLayer."""
        return adapters.ground_layer(msg, name, log_ns)

    def reopen(self) -> LogReplay:
        """The same log opened again, with files of its own (for a forked replay process)."""
        return LogReplay(self.paths, self.config, self.map_frame)


def open_log(paths: str | Path | Sequence[str | Path], config: Config | None = None,
             map_frame: MapFrame | None = None) -> LogReplay:
    """Open one log file/folder or the files of a split log for replay."""
    if isinstance(paths, str | Path):
        paths = [paths]
    return LogReplay(list(paths), config, map_frame)
