"""Pose-role messages (Odometry, PoseStamped, a /tf chain, NavSatFix) -> PoseSamples, for one replay run."""

from __future__ import annotations

from typing import Any, Protocol

from mapcheck.geo import MapFrame
from mapcheck.logs import adapters
from mapcheck.logs.issues import IssueLog, ReplayIssue
from mapcheck.logs.poses import GnssPoser, TfTree
from mapcheck.logs.roles import Roles
from mapcheck.logs.types import PoseSample


class PoseContext(Protocol):
    """What a PoseFeed reads of its replay (and ``map_frame``, which a GNSS feed sets when it was unknown)."""

    pose_kind: str
    roles: Roles
    map_frame_id: str
    base_frame_id: str
    map_frame: MapFrame | None


class PoseFeed:
    """Turns pose-role messages (Odometry, PoseStamped, /tf chain, NavSatFix) into PoseSamples."""

    def __init__(self, replay: PoseContext, tree: TfTree, issues: IssueLog) -> None:
        self.kind = replay.pose_kind
        self.topic = replay.roles.topic("pose")
        self.map_frame, self.base_frame = replay.map_frame_id, replay.base_frame_id
        self.tree, self.issues = tree, issues
        self.gnss = GnssPoser(replay.map_frame) if self.kind == "gnss" else None
        self.replay = replay
        self._warned_frame = False

    def _frame_warning(self, frame_id: str) -> None:
        if frame_id and frame_id != self.map_frame and not self._warned_frame:
            self._warned_frame = True
            self.issues.add(ReplayIssue("pose_frame", "info", f"{self.topic}: poses are in frame {frame_id!r}, "
                                        f"not {self.map_frame!r}; used as the map frame", topic=self.topic))

    def feed(self, msg: Any, msgtype: str, log_ns: int) -> list[PoseSample]:
        """The samples a pose-role message gives (none for a /tf pose source, which ``tf_update`` serves)."""
        if self.kind in ("odometry", "pose"):
            sample, frame_id, _ = adapters.pose_sample(msg, msgtype, log_ns)
            self._frame_warning(frame_id)
            return [sample]
        if self.kind == "gnss":
            assert self.gnss is not None
            out = self.gnss.add(adapters.gnss_fix(msg, log_ns))
            if self.replay.map_frame is None:
                self.replay.map_frame = self.gnss.map_frame
            return out
        return []

    def tf_update(self, child: str, stamp_ns: int) -> list[PoseSample]:
        """With a /tf pose source: the map -> base pose after a transform of ``child`` changed."""
        if self.kind != "tf" or child != self.base_frame:
            return []
        T = self.tree.chain(self.map_frame, self.base_frame)
        if T is None:
            root = self.tree.path_frames(self.base_frame)[-1]
            if root == self.base_frame:
                return []
            self._frame_warning(root)
            T = self.tree.chain(root, self.base_frame)
        return [] if T is None else [PoseSample(stamp_ns, T, "tf")]

    def flush(self) -> list[PoseSample]:
        """Samples still held back (GNSS heading needs the next fix)."""
        return self.gnss.flush() if self.gnss is not None else []
