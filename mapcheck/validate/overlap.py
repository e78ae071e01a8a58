"""Does a drive overlap the map? And the per-log skip policy of a validate run.

A drive overlaps the map when some of its ego poses (map frame, one per lidar sweep: ``LogResult.ego_trace``) lie
within ``OVERLAP_MARGIN_M`` of the map's bounds (``HDMap.bounds_m``: stop lines, lanelets, other ways), and, when
the log has GNSS fixes and the map is georeferenced, some of its fixes do too. The poses catch a map frame at
the wrong origin; the fixes catch a map of another place whose local extent happens to cover the poses.

``LogScreen`` applies the policy (docs/reliability.md): a log that cannot be replayed, has no inference frame or
does not overlap the map is skipped with its reason; when every log is unreadable, or none that can be read
overlaps the map, the run is an InputError (nothing is written).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mapcheck.config import Config
from mapcheck.errors import InputError, LogError
from mapcheck.hdmap import HDMap
from mapcheck.hdmap.frames import local_only_error
from mapcheck.typing import FloatArray
from mapcheck.validate.inputs import LogInput
from mapcheck.validate.process import LogResult, make_issue, no_frame_issue, trace_span_s

OVERLAP_MARGIN_M = 100.0  # how far outside the map's bounds a pose or fix may be and still count as on the map
GNSS_SAMPLES = 16  # GNSS fixes read per log, spread over its duration
FAR_M = 500e3  # beyond this, distances are great-circle ones to the map's centre (a projection far off is poor)
EARTH_RADIUS_M = 6_371_008.8
Bounds = tuple[float, float, float, float]


@dataclass(frozen=True)
class TrackOverlap:
    """How a set of positions lies against the map: how many, the fraction near the map, the nearest distance."""

    points: int
    fraction: float  # of the points within the margin of the map's bounds
    nearest_m: float  # distance of the nearest point to the bounds (0 inside)


def map_bounds(hdmap: HDMap) -> Bounds | None:
    """(min_x, min_y, max_x, max_y) of the map in its frame; None for a map with no geometry."""
    if not (hdmap.stop_lines or hdmap.lanelets or hdmap.extra_ways):
        return None
    return hdmap.bounds_m


def bounds_distance(bounds: Bounds, xy: FloatArray) -> FloatArray:
    """Distance (m) of each (x, y) to the rectangle ``bounds`` (0 inside)."""
    p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    dx = np.maximum(np.maximum(bounds[0] - p[:, 0], p[:, 0] - bounds[2]), 0.0)
    dy = np.maximum(np.maximum(bounds[1] - p[:, 1], p[:, 1] - bounds[3]), 0.0)
    return np.asarray(np.hypot(dx, dy), dtype=np.float64)


def _summarize(dist: FloatArray, margin_m: float) -> TrackOverlap | None:
    if len(dist) == 0:
        return None
    return TrackOverlap(len(dist), round(float(np.mean(dist <= margin_m)), 3), round(float(dist.min()), 1))


def track_overlap(bounds: Bounds, xy: FloatArray, margin_m: float = OVERLAP_MARGIN_M) -> TrackOverlap | None:
    """How the map-frame positions ``xy`` (N, 2) lie against ``bounds``; None when there are none."""
    p = np.round(np.asarray(xy, dtype=np.float64), 3)  # as cached, so a cached rerun gives the same facts
    return _summarize(bounds_distance(bounds, p.astype(np.float64)), margin_m)


def _great_circle_m(lat: FloatArray, lon: FloatArray, lat0: float, lon0: float) -> FloatArray:
    p1, p2 = np.radians(lat), math.radians(lat0)
    a = np.sin((p2 - p1) / 2) ** 2 + np.cos(p1) * math.cos(p2) * np.sin(np.radians(lon0 - lon) / 2) ** 2
    return np.asarray(2 * EARTH_RADIUS_M * np.arcsin(np.sqrt(np.clip(a, 0.0, 1.0))), dtype=np.float64)


def gnss_overlap(hdmap: HDMap, fixes: FloatArray, margin_m: float = OVERLAP_MARGIN_M) -> TrackOverlap | None:
    """How GNSS ``fixes`` (M, 3: t_s, lat, lon) lie against the map; None without fixes, geometry or georeference."""
    bounds = map_bounds(hdmap)
    if len(fixes) == 0 or bounds is None or not hdmap.frame.georeferenced:
        return None
    f = np.asarray(fixes, dtype=np.float64).reshape(-1, 3)
    with np.errstate(all="ignore"):
        dist = bounds_distance(bounds, hdmap.frame.from_wgs84(f[:, [2, 1]]))
    far = ~np.isfinite(dist) | (dist > FAR_M)
    if far.any():
        lon0, lat0 = hdmap.frame.to_wgs84(np.array([[(bounds[0] + bounds[2]) / 2, (bounds[1] + bounds[3]) / 2]]))[0]
        half_diag = 0.5 * math.hypot(bounds[2] - bounds[0], bounds[3] - bounds[1])
        gc = _great_circle_m(f[far, 1], f[far, 2], float(lat0), float(lon0)) - half_diag
        dist[far] = np.maximum(gc, 0.0)
    return _summarize(dist, margin_m)


def read_gnss_fixes(paths: Sequence[str | Path], config: Config, samples: int = GNSS_SAMPLES) -> FloatArray:
    """Up to ``samples`` valid GNSS fixes (M, 3: t_s, lat, lon) spread over the log; (0, 3) when it has none.

    The log is opened once more and read at ``samples`` points (a seek each in an indexed file; a damaged file is
    read from its start, up to ``samples`` fixes). Never raises: a log that cannot be read has no fixes here (its
    replay reports why).
    """
    from mapcheck.logs import adapters
    from mapcheck.logs.issues import IssueLog
    from mapcheck.logs.reader import merged_messages
    from mapcheck.logs.replay import open_log

    rows: dict[int, tuple[float, float, float]] = {}
    try:
        with open_log(list(paths), config) as replay:
            topic = replay.roles.topic("gnss")
            if not topic:
                return np.zeros((0, 3))
            salvaged = any(s.salvaged for s in replay.sources)
            span = max(0, replay.end_ns - replay.start_ns)
            starts = [None] if salvaged else [replay.start_ns + span * k // samples for k in range(samples)]
            for start in starts:
                for log_ns, _topic, msgtype, raw, src in merged_messages(replay.sources, {topic}, IssueLog(), start):
                    try:
                        fix = adapters.gnss_fix(src.deserialize(raw, msgtype), log_ns)
                    except Exception:  # noqa: BLE001 - a bad message is skipped (the replay reports it)
                        continue
                    ok = fix.status >= 0 and abs(fix.lat_deg) <= 90 and abs(fix.lon_deg) <= 180
                    if ok and math.isfinite(fix.lat_deg + fix.lon_deg) and (fix.lat_deg, fix.lon_deg) != (0.0, 0.0):
                        rows[fix.stamp_ns] = (fix.stamp_ns * 1e-9, fix.lat_deg, fix.lon_deg)
                        if not salvaged or len(rows) >= samples:
                            break
    except Exception:  # noqa: BLE001 - the overlap check must not end the run; the replay names the problem
        return np.zeros((0, 3))
    return np.array([rows[k] for k in sorted(rows)], dtype=np.float64).reshape(-1, 3)


@dataclass(frozen=True)
class LogOverlap:
    """A drive against the map: its ego poses and its GNSS fixes (each None where not available)."""

    ego: TrackOverlap | None
    gnss: TrackOverlap | None
    margin_m: float = OVERLAP_MARGIN_M

    @property
    def overlaps(self) -> bool:
        """False when the poses or the fixes all lie outside the map's bounds (plus the margin)."""
        return all(t is None or t.fraction > 0 for t in (self.ego, self.gnss))

    @property
    def failed_by(self) -> str:
        """Which check found no overlap: 'ego poses', 'GNSS fixes' or ''."""
        if self.ego is not None and self.ego.fraction == 0:
            return "ego poses"
        return "GNSS fixes" if self.gnss is not None and self.gnss.fraction == 0 else ""

    @property
    def nearest_m(self) -> float:
        """The nearest distance of the check that failed (else of the poses, else of the fixes; nan if none)."""
        for t in (self.ego, self.gnss):
            if t is not None and t.fraction == 0:
                return t.nearest_m
        t = self.ego or self.gnss
        return math.nan if t is None else t.nearest_m

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: ``fraction`` of the drive (ego poses) within the map's bounds, and the GNSS facts."""
        return {
            "fraction": None if self.ego is None else self.ego.fraction,
            "nearest_m": None if self.ego is None else self.ego.nearest_m,
            "poses": 0 if self.ego is None else self.ego.points,
            "gnss_fraction": None if self.gnss is None else self.gnss.fraction,
            "gnss_nearest_m": None if self.gnss is None else self.gnss.nearest_m,
            "gnss_fixes": 0 if self.gnss is None else self.gnss.points,
            "margin_m": self.margin_m,
        }


def distance_text(m: float) -> str:
    """12.3 km, 850 m."""
    return f"{m / 1000:.1f} km" if m >= 1000 else f"{m:.0f} m"


def no_overlap_reason(log_name: str, map_path: str, ov: LogOverlap) -> str:
    """Why a drive is not on the map, in one line."""
    by = f" by its {ov.failed_by}" if ov.failed_by == "GNSS fixes" else ""
    return (f"the drive {log_name} does not overlap the map {map_path} "
            f"(nearest {distance_text(ov.nearest_m)} away{by})")


HINT = "check --map or the map's origin"


@dataclass
class LogScreen:
    """The per-log skip policy of one validate run; what it found goes into the report per log."""

    hdmap: HDMap
    map_path: str
    config: Config
    margin_m: float = OVERLAP_MARGIN_M
    fixes: dict[LogInput, FloatArray] = field(default_factory=dict)
    overlap: dict[LogInput, LogOverlap] = field(default_factory=dict)
    added: dict[LogInput, list[dict[str, Any]]] = field(default_factory=dict)  # issues found here, not in replay
    skipped: dict[LogInput, dict[str, Any]] = field(default_factory=dict)  # the issue that skipped the log

    def __post_init__(self) -> None:
        if not self.hdmap.frame.georeferenced:  # changes.geojson is WGS84: fail now, not after every log
            raise local_only_error(self.map_path)

    def precheck(self, lg: LogInput) -> LogResult | None:
        """Read the log's GNSS fixes; when none is near the map, a stand-in result (the log is not processed).

        A log on an object store is not read here (that would download it on the client): it has no fixes, and
        ``apply`` checks its overlap from the ego poses its processing records.
        """
        self.fixes[lg] = np.zeros((0, 3)) if lg.remote else read_gnss_fixes(lg.paths, self.config)
        gnss = gnss_overlap(self.hdmap, self.fixes[lg], self.margin_m)
        if gnss is None or gnss.fraction > 0:
            return None
        ov = self.overlap[lg] = LogOverlap(None, gnss, self.margin_m)
        issue = make_issue("no_map_overlap", no_overlap_reason(lg.name, self.map_path, ov))
        return LogResult(lg.name, lg.sha256(), [], issues=[issue])

    def apply(self, logs: Sequence[LogInput], results: dict[LogInput, LogResult]) -> list[LogResult]:
        """The results to decide on, in log order; the others are recorded as skipped.

        Raises LogError when every log is unreadable, InputError when no readable log overlaps the map.
        """
        kept: list[LogResult] = []
        for lg in logs:
            skip = self._screen(lg, results[lg])
            if skip is None:
                kept.append(results[lg])
            else:
                self.skipped[lg] = skip
        if not kept:
            self._raise_if_unusable(logs)
        return kept

    def _screen(self, lg: LogInput, res: LogResult) -> dict[str, Any] | None:
        """The issue that skips ``res`` (unreadable, not on the map, no inference frame), or None to keep it."""
        skip = res.skip_issue()
        added = self.added.setdefault(lg, [])
        if skip is None or skip["kind"] == "no_inference_frame":  # a drive off the map: that is the reason
            bounds = map_bounds(self.hdmap)
            ego = None if bounds is None else track_overlap(bounds, res.ego_trace[:, 1:3], self.margin_m)
            gnss = gnss_overlap(self.hdmap, self.fixes.get(lg, np.zeros((0, 3))), self.margin_m)
            ov = self.overlap[lg] = LogOverlap(ego, gnss, self.margin_m)
            if not ov.overlaps:
                skip = make_issue("no_map_overlap", no_overlap_reason(lg.name, self.map_path, ov))
                added.append(skip)
        if skip is None and not res.frames:  # a result cached before no_inference_frame issues existed
            hz = float(self.config.get("validate", "inference_hz"))
            skip = no_frame_issue(len(res.ego_trace), trace_span_s(res.ego_trace), hz)
            added.append(skip)
        return skip

    def _raise_if_unusable(self, logs: Sequence[LogInput]) -> None:
        kinds = {self.skipped[lg]["kind"] for lg in logs}
        if kinds == {"log_unreadable"}:
            if len(logs) == 1:
                raise LogError(self.skipped[logs[0]]["message"])
            parts = "; ".join(f"{lg.name}: {self.skipped[lg]['message']}" for lg in logs)
            raise LogError(f"every drive log is unreadable ({parts})", hint="check the LOG paths")
        if kinds <= {"log_unreadable", "no_map_overlap"}:
            off = [lg for lg in logs if self.skipped[lg]["kind"] == "no_map_overlap"]
            if len(logs) == 1:
                raise InputError(self.skipped[off[0]]["message"], hint=HINT)
            parts = ", ".join(
                f"{lg.name} ({'unreadable' if lg not in off else distance_text(self.overlap[lg].nearest_m) + ' away'})"
                for lg in logs
            )
            raise InputError(f"no drive log overlaps the map {self.map_path}: {parts}", hint=HINT)

    def log_fields(self, lg: LogInput, res: LogResult) -> dict[str, Any]:
        """The report's per-log ``issues`` (the skipping one first, at most 50), ``overlap`` and ``skipped``."""
        skip = self.skipped.get(lg)
        issues = [*res.issues, *self.added.get(lg, [])]
        if skip is not None:
            issues = [skip, *(i for i in issues if i is not skip and i != skip)]
        ov = self.overlap.get(lg)
        return {
            "issues": issues[:50],
            "overlap": None if ov is None else ov.to_dict(),
            "skipped": None if skip is None else {"kind": skip["kind"], "reason": skip["message"]},
        }
