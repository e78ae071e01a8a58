"""The frame loop of LogReplay.frames: sweeps wait for poses in a bounded lookahead, then become SensorFrames."""

from __future__ import annotations

import dataclasses
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from mapcheck.errors import LogError
from mapcheck.geo import SE3
from mapcheck.logs import adapters
from mapcheck.logs.cameras import CameraFeed
from mapcheck.logs.issues import ReplayIssue
from mapcheck.logs.pointcloud import check_layout, decode_pointcloud2
from mapcheck.logs.posefeed import PoseFeed
from mapcheck.logs.poses import PoseTrack, TfTree
from mapcheck.logs.types import GroundLayer, LidarSweep, SensorFrame, TrackedObjects

if TYPE_CHECKING:
    from mapcheck.logs.source import ReplaySource

_HIST_MAX = 64


@dataclass
class _Pending:
    log_ns: int
    stamp_ns: int
    msg: Any
    stale: bool = False  # read before a clock reset: resolved at once, its poses will not come any more


class _Framer:
    def __init__(self, replay: ReplaySource, decode: bool) -> None:

        self.r = replay
        self.decode = decode
        self.issues = replay.run_issues
        self.tree = TfTree()
        self.track: PoseTrack = replay.new_track()
        self.feed: PoseFeed = PoseFeed(replay, self.tree, self.issues)
        self.lidar_topic = str(replay.roles.topic("lidar"))
        self.pending: deque[_Pending] = deque()
        self.tracks: deque[TrackedObjects] = deque(maxlen=_HIST_MAX)
        self.ground: dict[str, deque[GroundLayer]] = {}
        self.last_sweep_ns: int | None = None
        self.scale = 0.0
        self.extrinsic_warned = False
        self.static_extrinsics: dict[str, SE3] = {}
        hz = float(replay.config.get("logs", "camera_hz"))
        self.cameras = CameraFeed(replay.roles.cameras, self.issues, replay.base_frame_id,
                                  int(1e9 / hz) if hz > 0 else 0) if decode else None

    # -- inputs -----------------------------------------------------------------------------------------------
    def lidar(self, src: Any, raw: Any, msgtype: str, log_ns: int, start: int | None, end: int | None) -> None:
        msg = self.r.deserialize(src, raw, msgtype, self.lidar_topic, log_ns)
        if msg is None:
            return
        stamp = adapters.stamp_ns(msg, log_ns)
        last = self.last_sweep_ns
        if last is not None and stamp <= last:
            back = last - stamp
            if back > self.r.max_gap_ns:
                self.issues.warn("clock_backwards", f"{self.lidar_topic}: clock went back {back / 1e9:.3f} s at "
                                 f"log time {log_ns / 1e9:.3f} s", topic=self.lidar_topic, stamp_ns=stamp)
                for q in self.pending:  # sweeps of the old clock must not hold back those of the new one
                    q.stale = True
            else:
                self.issues.warn("out_of_order", f"{self.lidar_topic}: sweep stamp {stamp / 1e9:.3f} s is not "
                                 f"after {last / 1e9:.3f} s; skipped", topic=self.lidar_topic, stamp_ns=stamp,
                                 skipped_frames=1)
                return
        elif last is not None and stamp - last > self.r.max_gap_ns:
            self.issues.warn("sweep_gap", f"{self.lidar_topic}: {(stamp - last) / 1e9:.3f} s without sweeps before "
                             f"{stamp / 1e9:.3f} s (> logs.max_gap_s)", topic=self.lidar_topic, stamp_ns=stamp)
        self.last_sweep_ns = stamp
        if (start is not None and stamp < start) or (end is not None and stamp > end):
            return
        self.pending.append(_Pending(log_ns, stamp, msg))

    def other(self, role: str, msg: Any, msgtype: str, log_ns: int) -> None:
        if role in ("pose", "tf", "tf_static"):
            self.r.pose_step(role, msg, msgtype, log_ns, self.tree, self.feed, self.track)
            return
        if role.startswith(("image:", "camera_info:")):
            if self.cameras is not None:
                self.cameras.message(role, msg, msgtype, log_ns)
            return
        try:
            if role == "tracks":
                self.tracks.append(self.r.decode_tracks(msg, msgtype, log_ns))
            elif role in ("markings", "semantics"):
                self.ground.setdefault(role, deque(maxlen=_HIST_MAX)).append(self.r.decode_ground(msg, role, log_ns))
        except Exception as exc:  # noqa: BLE001 - a bad layer or track list is dropped, not fatal
            topic = self.r.roles.topic(role)
            self.issues.warn("decode_error", f"{topic}: {role} message at {log_ns / 1e9:.3f} s dropped ({exc})",
                             topic=topic, stamp_ns=log_ns)

    # -- output -----------------------------------------------------------------------------------------------
    def _extrinsic(self, sensor_frame: str) -> tuple[SE3, str]:
        base = self.r.base_frame_id
        if sensor_frame in ("", base):
            return SE3(), "tf"
        cached = self.static_extrinsics.get(sensor_frame)
        if cached is not None:
            return cached, "tf"
        T = self.tree.chain(base, sensor_frame)
        if T is not None:
            if self.tree.is_static_chain(base, sensor_frame):
                # /tf cannot override static edges: this extrinsic is final, and unless the pose itself comes
                # from /tf, dynamic transforms are not needed any more (their deserialization is skipped).
                self.static_extrinsics[sensor_frame] = T
                self.r.dynamic_tf_needed = self.r.pose_kind == "tf"
            return T, "tf"
        if self.r.config_extrinsic is not None:
            return self.r.config_extrinsic, "config"
        if not self.extrinsic_warned:
            self.extrinsic_warned = True
            self.issues.warn("extrinsic_default", f"no {base} -> {sensor_frame} transform in /tf_static or "
                             "logs.lidar_extrinsic; identity used", topic=self.lidar_topic)
        return SE3(), "identity"

    @staticmethod
    def _latest(hist: deque[Any], stamp: int) -> Any:
        best = None
        for item in hist:
            if item.stamp_ns <= stamp:
                best = item
        while len(hist) > 1 and hist[1].stamp_ns <= stamp:
            hist.popleft()
        return best

    def resolve(self, p: _Pending) -> SensorFrame | None:
        T, kind, why = self.track.interpolate(p.stamp_ns)
        if T is None:  # no trim here: a sweep of the old clock after a reset would drop the new clock's poses
            self.issues.add(ReplayIssue(str(kind), "warning", f"{why}; sweep skipped", topic=self.lidar_topic,
                                        stamp_ns=p.stamp_ns, skipped_frames=1))
            return None
        images = self.cameras.take(p.stamp_ns, self.tree, self.track) if self.cameras is not None else {}
        self.track.trim_before(p.stamp_ns)
        sweep: LidarSweep | None = None
        try:
            if self.decode:
                sweep = decode_pointcloud2(p.msg, p.stamp_ns)
            else:
                check_layout(p.msg)  # fields and sizes only, so a check names what decoding would fail on
        except LogError as exc:
            self.issues.add(ReplayIssue("decode_error", "warning", f"{self.lidar_topic}: sweep at "
                                        f"{p.stamp_ns / 1e9:.3f} s: {exc.message}; skipped",
                                        topic=self.lidar_topic, stamp_ns=p.stamp_ns, skipped_frames=1))
            return None
        if sweep is not None:
            if sweep.n_points == 0:
                self.issues.add(ReplayIssue("empty_sweep", "warning", f"{self.lidar_topic}: sweep at "
                                            f"{p.stamp_ns / 1e9:.3f} s has no finite points; skipped",
                                            topic=self.lidar_topic, stamp_ns=p.stamp_ns, skipped_frames=1))
                return None
            if sweep.intensity_scale > self.scale:
                self.scale = sweep.intensity_scale
            elif sweep.intensity_scale < self.scale:
                sweep = dataclasses.replace(sweep, intensity_scale=self.scale)  # a scale never shrinks mid-log
        else:
            sweep = LidarSweep(p.stamp_ns, adapters.frame(p.msg.header.frame_id), np.zeros((0, 3), np.float32),
                               np.zeros(0, np.float32))
        base_T_sensor, ext_src = self._extrinsic(adapters.frame(sweep.frame_id))
        ground = {name: g for name, h in self.ground.items() if (g := self._latest(h, p.stamp_ns)) is not None}
        return SensorFrame(
            stamp_ns=p.stamp_ns, sweep=sweep, map_T_base=T, base_T_sensor=base_T_sensor,
            tracks=self._latest(self.tracks, p.stamp_ns), ground=ground, pose_source=self.r.pose_kind,
            extrinsic_source=ext_src, images=images,
        )

    def ready(self, now_log_ns: int) -> Iterator[SensorFrame]:
        while self.pending:
            p = self.pending[0]
            newest = self.track.newest_ns
            waited = now_log_ns - p.log_ns > self.r.lookahead_ns
            if not (p.stale or waited or (newest is not None and newest > p.stamp_ns)):
                return
            self.pending.popleft()
            frame = self.resolve(p)
            if frame is not None:
                yield frame

    def drain(self) -> Iterator[SensorFrame]:
        for s in self.feed.flush():
            self.track.add(s)
        while self.pending:
            frame = self.resolve(self.pending.popleft())
            if frame is not None:
                yield frame


def run_frames(replay: ReplaySource, start_ns: int | None, end_ns: int | None, decode: bool) -> Iterator[SensorFrame]:
    """The frame loop (see module doc); ``decode=False`` skips cloud decoding (frames carry empty sweeps)."""
    f = _Framer(replay, decode)
    # The check pass (decode=False) times sweeps against poses only: tracks and ground layers are not read.
    roles = ["lidar", "pose", "tracks", "markings", "semantics", "cameras"] if decode else ["lidar", "pose"]
    stop_log = None if end_ns is None else end_ns + replay.lookahead_ns + replay.max_gap_ns
    # log time and header stamps can differ (clock offsets): start reading a margin early, never late
    start_log = None if start_ns is None else start_ns - 4 * (replay.lookahead_ns + replay.max_gap_ns)
    peak_pending = peak_poses = 0
    for role, msg, msgtype, log_ns in replay.stream(roles, start_log):
        if role == "lidar":
            src, raw = msg
            f.lidar(src, raw, msgtype, log_ns, start_ns, end_ns)
        else:
            f.other(role, msg, msgtype, log_ns)
        peak_pending = max(peak_pending, len(f.pending))
        peak_poses = max(peak_poses, len(f.track.samples))
        replay.stats = {"pending_sweeps": peak_pending, "pose_samples": peak_poses}
        yield from f.ready(log_ns)
        if stop_log is not None and log_ns > stop_log and not f.pending:
            break
    yield from f.drain()
