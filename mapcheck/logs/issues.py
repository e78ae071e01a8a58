"""ReplayIssue: a structured finding about a log (gaps, jumps, broken files), and a bounded collector."""

from __future__ import annotations

import re
from collections import Counter
from dataclasses import asdict, dataclass
from typing import Any

# kind -> what it means (documented in docs/logs.md)
ISSUE_KINDS: dict[str, str] = {
    "sweep_gap": "more than logs.max_gap_s between consecutive lidar sweeps",
    "pose_gap": "the pose samples bracketing a sweep are more than logs.max_gap_s apart; sweep skipped",
    "pose_missing": "no pose before and after a sweep (outside the pose track); sweep skipped",
    "pose_jump": "implied jump between pose samples above logs.max_pose_jump_m; sweeps in between skipped",
    "out_of_order": "a stamp on a topic is older than the one before it; message dropped",
    "clock_backwards": "a topic's clock jumped back by more than logs.max_gap_s; replay restarts its buffers",
    "decode_error": "a message could not be deserialized or decoded; dropped",
    "empty_sweep": "a lidar sweep with no finite points; skipped",
    "invalid_pose": "a pose with a non-finite value or a zero quaternion; dropped",
    "extrinsic_default": "no base_link -> lidar transform in /tf_static or config; identity used",
    "log_truncated": "a file ends or breaks mid-way; messages up to the break are used",
    "unreadable_file": "a file of a split log could not be read at all; the others are used",
    "unknown_type": "a topic's message type has no definition in the log or mapcheck's typestore",
    "pose_frame": "the pose is given in a frame other than the map frame; it is used as the map frame",
    "gnss_pose": "poses come from GNSS fixes (heading from motion)",
    "crc_mismatch": "an MCAP chunk's records do not match its uncompressed_crc; the chunk's messages are skipped",
    "camera_info_missing": "a camera has no CameraInfo (or none yet): its images are ignored",
    "camera_extrinsic_missing": "no base_link -> camera optical frame transform: the camera's images are ignored",
    "camera_size_mismatch": "a camera's images do not have its CameraInfo's size (nor a scaled one); ignored",
    "image_decode_error": "a camera image could not be decoded (broken JPEG, unsupported encoding); dropped",
}

SEVERITIES = ("info", "warning", "error")

# kind -> what happened to the frames an issue of that kind skipped (for "N sweeps failed to decode (...)")
SKIP_WHAT: dict[str, str] = {
    "decode_error": "failed to decode",
    "empty_sweep": "had no finite points",
    "pose_missing": "had no pose before and after them",
    "pose_gap": "fell into pose gaps",
    "pose_jump": "fell between pose jumps",
    "out_of_order": "were out of order",
}
# the "TOPIC: sweep at 12.3 s: " / "TOPIC: message at log time 12.3 s " head of a message, and its "; skipped" tail
_MSG_HEAD = re.compile(r"^(?:\S+: )?(?:sweep|message) at (?:log time )?-?[\d.]+ s:? ")
_MSG_TAIL = re.compile(r";? (?:sweep )?skipped$")


@dataclass(frozen=True)
class ReplayIssue:
    """One finding: ``kind`` (see ISSUE_KINDS), ``severity`` (info|warning|error) and a readable message."""

    kind: str
    severity: str
    message: str
    topic: str | None = None
    stamp_ns: int | None = None
    source: str | None = None
    skipped_frames: int = 0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return asdict(self)


class IssueLog:
    """Collects issues; keeps at most ``max_kept`` in full (counts are always exact) so memory stays flat."""

    def __init__(self, max_kept: int = 500) -> None:
        self.max_kept = max_kept
        self.items: list[ReplayIssue] = []
        self.counts: Counter[str] = Counter()
        self.skipped_frames = 0
        self.skipped_by_kind: Counter[str] = Counter()
        self.first_skip: dict[str, str] = {}  # kind -> message of its first issue that skipped frames

    def add(self, issue: ReplayIssue) -> None:
        """Record one issue."""
        self.counts[issue.kind] += 1
        self.skipped_frames += issue.skipped_frames
        if issue.skipped_frames:
            self.skipped_by_kind[issue.kind] += issue.skipped_frames
            self.first_skip.setdefault(issue.kind, issue.message)
        if len(self.items) < self.max_kept:
            self.items.append(issue)

    def warn(self, kind: str, message: str, **kw: Any) -> None:
        """Shorthand for a warning."""
        self.add(ReplayIssue(kind, "warning", message, **kw))

    def skipped_summary(self, noun: str = "frames") -> str:
        """Why frames were skipped, most first: ``"60 sweeps failed to decode (PointCloud2 has no z field)"``.

        The reason in brackets is the first such issue's own (decode errors and other kinds without a fixed
        meaning); '' when nothing was skipped.
        """
        parts = []
        for kind, n in self.skipped_by_kind.most_common():
            what = SKIP_WHAT.get(kind, f"were skipped ({kind})")
            part = f"{n} {noun} {what}"
            if kind == "decode_error" or kind not in SKIP_WHAT:
                reason = _MSG_TAIL.sub("", _MSG_HEAD.sub("", self.first_skip.get(kind, "")))
                part += f" ({reason})" if reason else ""
            parts.append(part)
        return "; ".join(parts)

    def summary(self) -> dict[str, Any]:
        """Counts per kind, skipped frames and whether the list was cut."""
        return {
            "counts": dict(sorted(self.counts.items())),
            "skipped_frames": self.skipped_frames,
            "truncated": sum(self.counts.values()) > len(self.items),
        }
