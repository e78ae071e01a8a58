"""Pose handling for replay: a tf tree, a bounded pose track with interpolation and jump checks, GNSS -> map.

``PoseTrack`` keeps pose samples in stamp order inside a sliding window, drops out-of-order samples, resets on a
clock that jumps back, and flags implied jumps: the displacement between two samples minus what the velocity
predicts (the samples' own velocity, else the previous pair's), above ``max_jump_m``.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from mapcheck.geo import SE3, MapFrame
from mapcheck.logs.issues import IssueLog
from mapcheck.logs.types import GnssFix, PoseSample
from mapcheck.typing import FloatArray

MAX_COORD_M = 1e7  # positions beyond 10,000 km are corrupt data, not poses


class TfTree:
    """Latest transform per child frame (static and dynamic); ``chain`` walks child -> parent links."""

    def __init__(self) -> None:
        self.edges: dict[str, tuple[str, SE3, int, bool]] = {}  # child -> (parent, parent_T_child, stamp, static)

    def add(self, parent: str, child: str, stamp_ns: int, parent_T_child: SE3, static: bool) -> None:
        """Set the edge parent -> child."""
        old = self.edges.get(child)
        if old is not None and old[3] and not static:
            return  # a static edge is not overridden by /tf
        self.edges[child] = (parent, parent_T_child, stamp_ns, static)

    def chain(self, target: str, source: str, max_depth: int = 32) -> SE3 | None:
        """target_T_source through the tree, or None when source does not reach target."""
        if target == source:
            return SE3()
        T = SE3()
        node = source
        for _ in range(max_depth):
            edge = self.edges.get(node)
            if edge is None:
                break
            parent, p_T_c, _, _ = edge
            T = p_T_c.compose(T)
            if parent == target:
                return T
            node = parent
        back = self.chain(source, target, max_depth) if self._reaches(target, source) else None
        return None if back is None else back.inverse()

    def is_static_chain(self, target: str, source: str) -> bool:
        """True when ``source`` reaches ``target`` (either way round) through static edges only."""
        for a, b in ((source, target), (target, source)):
            node, ok = a, True
            for _ in range(32):
                edge = self.edges.get(node)
                if edge is None:
                    ok = False
                    break
                ok = ok and edge[3]
                if edge[0] == b:
                    if ok:
                        return True
                    break
                node = edge[0]
        return False

    def _reaches(self, frm: str, to: str) -> bool:
        node = frm
        for _ in range(32):
            edge = self.edges.get(node)
            if edge is None:
                return False
            if edge[0] == to:
                return True
            node = edge[0]
        return False

    def path_frames(self, source: str) -> list[str]:
        """Frames from ``source`` up to the root."""
        out = [source]
        while out[-1] in self.edges and len(out) < 32:
            out.append(self.edges[out[-1]][0])
        return out


@dataclass
class TrackSample:
    """A pose in the track; ``jump_before`` marks an implied jump from the previous sample."""

    stamp_ns: int
    pose: PoseSample
    jump_before: bool = False
    jump_m: float = 0.0


class PoseTrack:
    """Pose samples in stamp order within ``window_ns`` of the newest; interpolation to any stamp inside."""

    def __init__(self, max_gap_ns: int, max_jump_m: float, window_ns: int, issues: IssueLog, topic: str) -> None:
        self.max_gap_ns = max_gap_ns
        self.max_jump_m = max_jump_m
        self.window_ns = window_ns
        self.issues = issues
        self.topic = topic
        self.samples: deque[TrackSample] = deque()
        self._stamps: deque[int] = deque()
        self.resets = 0
        self.accepted = 0

    @property
    def newest_ns(self) -> int | None:
        """Stamp of the newest sample."""
        return self.samples[-1].stamp_ns if self.samples else None

    def add(self, p: PoseSample) -> bool:
        """Append a sample; returns False when it was dropped (out of order) and True otherwise."""
        if not bool(np.all(np.abs(p.map_T_base.translation) < MAX_COORD_M)):  # NaN fails this too
            self.issues.warn("invalid_pose", f"{self.topic}: pose at {p.stamp_ns / 1e9:.3f} s has a non-finite or "
                             f"absurd position {p.map_T_base.translation.tolist()}; dropped", topic=self.topic,
                             stamp_ns=p.stamp_ns)
            return False
        if self.samples:
            last = self.samples[-1]
            if p.stamp_ns <= last.stamp_ns:
                back = last.stamp_ns - p.stamp_ns
                if back > self.max_gap_ns:
                    self.issues.warn("clock_backwards", f"{self.topic}: clock went back {back / 1e9:.3f} s; "
                                     "pose history restarted", topic=self.topic, stamp_ns=p.stamp_ns)
                    self.clear()
                    self.resets += 1
                else:
                    self.issues.warn("out_of_order", f"{self.topic}: pose stamp {p.stamp_ns} is not after "
                                     f"{last.stamp_ns}; dropped", topic=self.topic, stamp_ns=p.stamp_ns)
                    return False
        sample = TrackSample(p.stamp_ns, p)
        if self.samples:
            sample.jump_m = self._implied_jump(p)
            if sample.jump_m > self.max_jump_m:
                sample.jump_before = True
                self.issues.warn("pose_jump", f"{self.topic}: implied jump of {sample.jump_m:.2f} m at "
                                 f"{p.stamp_ns / 1e9:.3f} s (> logs.max_pose_jump_m {self.max_jump_m:g})",
                                 topic=self.topic, stamp_ns=p.stamp_ns)
        self.samples.append(sample)
        self._stamps.append(p.stamp_ns)
        self.accepted += 1
        while len(self.samples) > 2 and self.samples[-1].stamp_ns - self.samples[1].stamp_ns > self.window_ns:
            self.samples.popleft()
            self._stamps.popleft()
        return True

    def _velocity(self, a: PoseSample, b: PoseSample) -> FloatArray | None:
        if a.velocity_mps is not None and b.velocity_mps is not None:
            return 0.5 * (np.asarray(a.velocity_mps) + np.asarray(b.velocity_mps))
        if len(self.samples) >= 2:
            p0, p1 = self.samples[-2].pose, self.samples[-1].pose
            dt = (p1.stamp_ns - p0.stamp_ns) / 1e9
            if dt > 0 and not self.samples[-1].jump_before:
                return (p1.map_T_base.translation - p0.map_T_base.translation) / dt
        return None

    def _implied_jump(self, p: PoseSample) -> float:
        prev = self.samples[-1].pose
        dt = (p.stamp_ns - prev.stamp_ns) / 1e9
        delta = p.map_T_base.translation - prev.map_T_base.translation
        v = self._velocity(prev, p)
        if v is None:
            return 0.0  # nothing to predict from yet
        return float(np.linalg.norm((delta - v * dt)[:2]))

    def clear(self) -> None:
        """Forget all samples."""
        self.samples.clear()
        self._stamps.clear()

    def trim_before(self, stamp_ns: int) -> None:
        """Drop samples no longer needed for stamps >= ``stamp_ns`` (keeps the one just before)."""
        while len(self.samples) > 1 and self.samples[1].stamp_ns <= stamp_ns:
            self.samples.popleft()
            self._stamps.popleft()

    def bracket(self, stamp_ns: int) -> tuple[TrackSample | None, TrackSample | None]:
        """The samples at or before and at or after ``stamp_ns``."""
        i = bisect.bisect_left(self._stamps, stamp_ns)
        after = self.samples[i] if i < len(self.samples) else None
        if after is not None and after.stamp_ns == stamp_ns:
            return after, after
        before = self.samples[i - 1] if i > 0 else None
        return before, after

    def interpolate(self, stamp_ns: int) -> tuple[SE3 | None, str | None, str]:
        """(map_T_base, None, source) at the stamp, or (None, issue kind, reason)."""
        a, b = self.bracket(stamp_ns)
        if a is None or b is None:
            side = "before the first" if a is None else "after the last"
            near = b if a is None else a
            why = f"sweep at {stamp_ns / 1e9:.3f} s is {side} pose sample"
            if near is not None and abs(near.stamp_ns - stamp_ns) > 60 * 10**9:
                why += f" ({abs(near.stamp_ns - stamp_ns) / 1e9:.0f} s away: lidar and pose clocks differ)"
            return None, "pose_missing", why
        if a is b:
            return a.pose.map_T_base, None, a.pose.source
        gap = b.stamp_ns - a.stamp_ns
        if gap > self.max_gap_ns:
            return None, "pose_gap", f"poses around {stamp_ns / 1e9:.3f} s are {gap / 1e9:.3f} s apart"
        if b.jump_before:
            return None, "pose_jump", f"pose jumps {b.jump_m:.2f} m between {a.stamp_ns / 1e9:.3f} and " \
                                      f"{b.stamp_ns / 1e9:.3f} s"
        t = (stamp_ns - a.stamp_ns) / gap
        return a.pose.map_T_base.interpolate(b.pose.map_T_base, t), None, a.pose.source


class GnssPoser:
    """NavSatFix -> map-frame PoseSample, heading from motion (central difference, one-fix delay).

    ``map_frame`` None: a transverse Mercator at the first valid fix. z is altitude above the first fix.
    Fixes with status < 0 or non-finite coordinates are dropped. Heading holds while the vehicle stands still
    (< ``min_move_m`` between neighbours); before the first motion it is the first motion's heading.
    """

    def __init__(self, map_frame: MapFrame | None = None, min_move_m: float = 0.3) -> None:
        self.map_frame = map_frame
        self.min_move_m = min_move_m
        self.alt0: float | None = None
        self._fixes: deque[tuple[int, FloatArray]] = deque(maxlen=3)
        self._yaw: float | None = None
        self._waiting: list[tuple[int, FloatArray]] = []  # fixes before the first heading is known
        self.dropped = 0

    def _xyz(self, fix: GnssFix) -> FloatArray | None:
        if fix.status < 0 or not (math.isfinite(fix.lat_deg) and math.isfinite(fix.lon_deg)):
            self.dropped += 1
            return None
        if self.map_frame is None:
            self.map_frame = MapFrame.transverse_mercator(fix.lat_deg, fix.lon_deg)
        if self.alt0 is None:
            self.alt0 = fix.alt_m if math.isfinite(fix.alt_m) else 0.0
        xy = self.map_frame.from_wgs84(np.array([[fix.lon_deg, fix.lat_deg]]))[0]
        z = fix.alt_m - self.alt0 if math.isfinite(fix.alt_m) else 0.0
        return np.array([xy[0], xy[1], z])

    def _pose(self, stamp_ns: int, xyz: FloatArray, yaw: float) -> PoseSample:
        c, s = math.cos(yaw), math.sin(yaw)
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return PoseSample(stamp_ns, SE3(R, xyz), "gnss")

    def _emit(self, stamp_ns: int, xyz: FloatArray, yaw: float | None) -> list[PoseSample]:
        if yaw is not None:
            self._yaw = yaw
        if self._yaw is None:
            self._waiting.append((stamp_ns, xyz))
            return []
        out = [self._pose(t, p, self._yaw) for t, p in self._waiting]
        self._waiting.clear()
        out.append(self._pose(stamp_ns, xyz, self._yaw))
        return out

    def _heading(self, a: FloatArray, b: FloatArray) -> float | None:
        d = b - a
        return math.atan2(d[1], d[0]) if math.hypot(d[0], d[1]) >= self.min_move_m else None

    def add(self, fix: GnssFix) -> list[PoseSample]:
        """Feed one fix; returns the poses that became complete (the previous fix, usually)."""
        xyz = self._xyz(fix)
        if xyz is None:
            return []
        self._fixes.append((fix.stamp_ns, xyz))
        if len(self._fixes) < 2:
            return []
        mid = self._fixes[-2]
        first = self._fixes[0] if len(self._fixes) == 3 else self._fixes[-2]
        return self._emit(mid[0], mid[1], self._heading(first[1], self._fixes[-1][1]))

    def flush(self) -> list[PoseSample]:
        """Poses for the fixes still held at the end of the log."""
        if not self._fixes:
            return []
        last = self._fixes[-1]
        yaw = self._heading(self._fixes[-2][1], last[1]) if len(self._fixes) >= 2 else None
        out = self._emit(last[0], last[1], yaw)
        if self._yaw is None and self._waiting:  # never moved: heading 0
            out = [self._pose(t, p, 0.0) for t, p in self._waiting]
            self._waiting.clear()
        self._fixes.clear()
        return out
