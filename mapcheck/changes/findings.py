"""The findings a validate run decides, and the thresholds of its decision rules."""

from __future__ import annotations

import datetime as dt
import math
from dataclasses import dataclass, field

from mapcheck.typing import FloatArray

FINDINGS = ("confirmed", "moved", "missing", "new", "unobserved")


def night_of_ns(stamp_ns: int) -> str:
    """The night (UTC date, YYYY-MM-DD) of a log time."""
    return dt.datetime.fromtimestamp(stamp_ns / 1e9, dt.UTC).strftime("%Y-%m-%d")


@dataclass(frozen=True)
class DecisionParams:
    """Thresholds of the decision rules.

    Only ``moved_threshold_m`` is set from the config (``[validate] moved_threshold_m``); the others are the
    rules' constants, measured on the simulated towns (docs/changes.md), and are set in code.
    """

    moved_threshold_m: float = 0.5
    decide_p: float = 0.95
    min_observations: int = 3
    max_offset_spread_m: float = 0.35
    cluster_radius_m: float = 2.0
    cluster_angle_deg: float = 12.0
    pair_radius_m: float = 8.0
    min_cluster_frames: int = 2
    min_traffic_stops: int = 2  # frames with traffic waiting at an undetected line that keep it from "missing"
    drive_through_mps: float = 2.5  # the ego crossed a sign-controlled line never slower than this: it did not stop
    p_through_present: float = 0.05  # P(the ego drives through without stopping | the stop line is there)
    p_through_absent: float = 0.8  # P(... | there is no stop line)
    max_through_evidence: int = 2  # drive-throughs counted at most (they are not independent of the route)
    duplicate_perp_m: float = 2.5  # a new cluster this close along a known line is more of that line's paint
    min_new_length_m: float = 1.5  # a stop line spans at least half a lane
    rotated_perp_m: float = 1.5  # a new cluster centred this close on known paint ...
    rotated_angle_deg: float = 35.0  # ... and rotated up to this against it is that paint
    close_bins: int = 1  # "missing" needs an observation in the first this many range bins (or a drive-through)
    min_worn_moved: int = 3  # consistent detections that make a rarely seen line with traffic at it "moved"
    close_worn_factor: float = 0.5  # worn paint within 10 m is detected at >= this fraction of the bin's recall
    worn_floor_p: float = 1e-3  # below this P(every close look missed worn paint), waiting traffic is not "worn paint"


@dataclass(frozen=True)
class Finding:
    """One finding about a map stop line or a new line; geometries are (K, 2) map-frame polylines."""

    finding: str
    stop_line_id: int | None
    intersection_id: str
    confidence: float
    observations: int
    detections: int
    map_xy_m: FloatArray | None
    observed_xy_m: FloatArray | None
    offset_m: float = 0.0
    offset_xy_m: tuple[float, float] = (0.0, 0.0)
    angle_deg: float = 0.0
    logs: tuple[str, ...] = ()
    first_seen_ns: int | None = None
    last_seen_ns: int | None = None
    decisive_frames: tuple[tuple[str, int], ...] = field(default_factory=tuple)
    note: str = ""
    first_appeared: str | None = None  # a change's first night (YYYY-MM-DD) in a window of nights (changes/window.py)

    @property
    def centre_xy_m(self) -> tuple[float, float]:
        """Mean of the observed geometry (else the map's); NaN when there is neither."""
        xy = self.observed_xy_m if self.observed_xy_m is not None else self.map_xy_m
        if xy is None:
            return (math.nan, math.nan)
        c = xy.mean(axis=0)
        return (float(c[0]), float(c[1]))

    @property
    def match_rate(self) -> float:
        """Detections per observation (0 when never observed)."""
        return self.detections / self.observations if self.observations else 0.0
