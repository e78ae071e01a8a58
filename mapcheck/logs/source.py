"""What the frame loop and the replay process need of an open log (``mapcheck.logs.replay.LogReplay`` is one).

A Protocol, so that ``framing`` and ``prefetch`` sit below ``replay`` and import nothing from it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any, Protocol

from mapcheck.config import Config
from mapcheck.geo import SE3, MapFrame
from mapcheck.logs.issues import IssueLog
from mapcheck.logs.posefeed import PoseFeed
from mapcheck.logs.poses import PoseTrack, TfTree
from mapcheck.logs.reader import Source
from mapcheck.logs.roles import Roles
from mapcheck.logs.types import GroundLayer, PoseSample, SensorFrame, TrackedObjects


class ReplaySource(Protocol):
    """An open log: its settings, the issues of the current run, and its message stream."""

    paths: list[Path]
    config: Config
    where: str
    roles: Roles
    pose_kind: str
    map_frame_id: str
    base_frame_id: str
    map_frame: MapFrame | None
    lookahead_ns: int
    max_gap_ns: int
    dynamic_tf_needed: bool
    config_extrinsic: SE3 | None
    stats: dict[str, int]
    run_issues: IssueLog

    def new_track(self) -> PoseTrack:
        """A pose track with the log's gap and jump limits."""
        ...

    def stream(self, roles: Sequence[str], start_log_ns: int | None = None) -> Iterator[tuple[str, Any, str, int]]:
        """(role, message, type, log time) of the given roles in log-time order."""
        ...

    def deserialize(self, src: Source, raw: Any, msgtype: str, topic: str, log_ns: int) -> Any:
        """A raw message decoded, or None (with an issue) when it cannot be."""
        ...

    def pose_step(self, role: str, msg: Any, msgtype: str, log_ns: int, tree: TfTree, feed: PoseFeed,
                  track: PoseTrack) -> list[PoseSample]:
        """Handle a pose/tf message; the samples the track accepted."""
        ...

    def decode_tracks(self, msg: Any, msgtype: str, log_ns: int) -> TrackedObjects:
        """A tracks message -> TrackedObjects."""
        ...

    def decode_ground(self, msg: Any, name: str, log_ns: int) -> GroundLayer:
        """A ground-layer message -> GroundLayer."""
        ...

    def frames(self, start_ns: int | None = None, end_ns: int | None = None, prefetch: bool | None = None,
               prepare: Callable[[SensorFrame], SensorFrame] | None = None) -> Iterator[SensorFrame]:
        """Time-aligned SensorFrames."""
        ...

    def reopen(self) -> ReplaySource:
        """The same log opened again with files of its own."""
        ...

    def close(self) -> None:
        """Close the log's files."""
        ...
