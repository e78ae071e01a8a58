"""The HD-map data model: stop lines, lanelets, regulatory elements, intersections (map frame, metres)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

from mapcheck.errors import MapError
from mapcheck.geo import MapFrame
from mapcheck.hdmap.planar import interpolate
from mapcheck.typing import FloatArray

if TYPE_CHECKING:
    from shapely.geometry import LineString


@dataclass(frozen=True)
class StopLine:
    """A painted stop line (a way tagged ``type=stop_line``).

    ``xy_m`` (K, 2) map-frame polyline; ``lanelet_ids`` the lanelets whose driving it stops (their end lies on
    the line, or a regulatory element of theirs references it); ``heading_rad`` the driving direction of those
    lanelets at the line (NaN when unknown).
    """

    id: int
    xy_m: FloatArray
    tags: dict[str, str] = field(default_factory=dict)
    z_m: FloatArray | None = None
    regulatory_element_ids: tuple[int, ...] = ()
    referencing_lanelet_ids: tuple[int, ...] = ()
    lanelet_ids: tuple[int, ...] = ()
    heading_rad: float = float("nan")
    intersection_id: str = ""

    def __post_init__(self) -> None:
        if self.xy_m.ndim != 2 or self.xy_m.shape[0] < 2 or self.xy_m.shape[1] != 2:
            raise MapError(f"stop line {self.id} needs at least two points, got shape {self.xy_m.shape}")

    @property
    def geometry(self) -> LineString:
        """Shapely LineString in the map frame."""
        from shapely.geometry import LineString

        return LineString(self.xy_m)

    @property
    def length_m(self) -> float:
        """Polyline length in metres."""
        return float(np.sum(np.linalg.norm(np.diff(self.xy_m, axis=0), axis=1)))

    @property
    def midpoint_m(self) -> FloatArray:
        """Point halfway along the line (as shapely's ``interpolate(0.5, normalized=True)``)."""
        return interpolate(self.xy_m, 0.5)

    @property
    def orientation_rad(self) -> float:
        """Angle of the chord from first to last point, in [0, pi)."""
        d = self.xy_m[-1] - self.xy_m[0]
        return math.atan2(float(d[1]), float(d[0])) % math.pi

    @property
    def referenced(self) -> bool:
        """True when some regulatory element references the line."""
        return bool(self.regulatory_element_ids)


@dataclass(frozen=True)
class ImplicitStopLine:
    """Where a lanelet with a traffic_light/traffic_sign element but no ref_line ends: not paint."""

    lanelet_id: int
    regulatory_element_id: int
    xy_m: FloatArray  # (2, 2) the lanelet's end edge


@dataclass(frozen=True)
class Lanelet:
    """A lanelet with left/right bounds (map frame) and its regulatory elements."""

    id: int
    left_m: FloatArray
    right_m: FloatArray
    left_id: int
    right_id: int
    tags: dict[str, str] = field(default_factory=dict)
    regulatory_element_ids: tuple[int, ...] = ()
    successors: tuple[int, ...] = ()
    predecessors: tuple[int, ...] = ()

    @cached_property
    def centerline_m(self) -> FloatArray:
        """(K, 2) centerline from resampling both bounds to a common count (computed once)."""
        n = max(len(self.left_m), len(self.right_m), 2)
        return 0.5 * (_resample(self.left_m, n) + _resample(self.right_m, n))

    @property
    def start_m(self) -> FloatArray:
        """(2, 2) the entry edge (left start, right start)."""
        return np.array([self.left_m[0], self.right_m[0]])

    @property
    def end_m(self) -> FloatArray:
        """(2, 2) the exit edge (left end, right end)."""
        return np.array([self.left_m[-1], self.right_m[-1]])

    @property
    def heading_end_rad(self) -> float:
        """Driving direction at the end of the lanelet."""
        c = self.centerline_m
        d = c[-1] - c[-2]
        return math.atan2(float(d[1]), float(d[0]))

    @property
    def length_m(self) -> float:
        """Centerline length in metres."""
        c = self.centerline_m
        return float(np.sum(np.linalg.norm(np.diff(c, axis=0), axis=1)))

    @property
    def is_road(self) -> bool:
        """False for crosswalks, walkways and other non-vehicle lanelets."""
        return self.tags.get("subtype", "road") not in {"crosswalk", "walkway", "stairs", "bicycle_lane"}


@dataclass(frozen=True)
class RegulatoryElement:
    """A regulatory element relation: members by role."""

    id: int
    subtype: str
    tags: dict[str, str]
    members: tuple[tuple[str, str, int], ...]  # (type: node|way|relation, role, ref)

    def refs(self, role: str, kind: str = "way") -> tuple[int, ...]:
        """Member ids with a role."""
        return tuple(ref for t, r, ref in self.members if r == role and t == kind)


@dataclass(frozen=True)
class Intersection:
    """A group of stop lines that belong to one junction; ``id`` is stable for the same map."""

    id: str
    stop_line_ids: tuple[int, ...]
    lanelet_ids: tuple[int, ...]
    center_m: FloatArray


@dataclass(frozen=True)
class MapProblem:
    """A problem found while loading in tolerant mode (Lanelet2 ``loadRobust`` style)."""

    code: str  # dotted check name, e.g. "stop_line.zero_length"
    severity: str  # error | warning
    primitive: str  # node | way | relation | file
    id: int | None
    message: str

    def __str__(self) -> str:
        where = f"{self.primitive} {self.id}" if self.id is not None else self.primitive
        return f"[{self.severity}] {self.code} ({where}): {self.message}"


@dataclass(frozen=True)
class HDMap:
    """A loaded HD map in its map frame."""

    source: str
    frame: MapFrame
    stop_lines: dict[int, StopLine]
    lanelets: dict[int, Lanelet]
    regulatory_elements: dict[int, RegulatoryElement]
    intersections: dict[str, Intersection]
    implicit_stop_lines: tuple[ImplicitStopLine, ...] = ()
    problems: tuple[MapProblem, ...] = ()
    format: str = "lanelet2"
    frame_rule: str = ""
    extra_ways: dict[int, tuple[dict[str, str], FloatArray]] = field(default_factory=dict, repr=False)

    @property
    def bounds_m(self) -> tuple[float, float, float, float]:
        """(min_x, min_y, max_x, max_y) over lanelets and stop lines; zeros for an empty map."""
        arrays = [sl.xy_m for sl in self.stop_lines.values()]
        arrays += [lt.left_m for lt in self.lanelets.values()] + [lt.right_m for lt in self.lanelets.values()]
        arrays += [xy for _, xy in self.extra_ways.values()]
        if not arrays:
            return (0.0, 0.0, 0.0, 0.0)
        allp = np.concatenate(arrays)
        return (float(allp[:, 0].min()), float(allp[:, 1].min()), float(allp[:, 0].max()), float(allp[:, 1].max()))

    def stop_line_list(self) -> list[StopLine]:
        """Stop lines sorted by id."""
        return [self.stop_lines[k] for k in sorted(self.stop_lines)]


def _resample(xy: FloatArray, n: int) -> FloatArray:
    """Resample a polyline to ``n`` points evenly spaced by arc length."""
    d = xy[1:] - xy[:-1]  # np.diff, and below np.concatenate and np.column_stack, without their call overhead
    s = np.zeros(max(len(xy), 1))
    np.cumsum(np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]), out=s[1:])  # np.linalg.norm's sum
    if s[-1] <= 0:
        return np.repeat(xy[:1], n, axis=0)
    t = np.arange(n) * (s[-1] / (n - 1))  # np.linspace(0, s[-1], n), bit for bit
    t[-1] = s[-1]
    out = np.empty((n, 2))
    out[:, 0] = np.interp(t, s, xy[:, 0])
    out[:, 1] = np.interp(t, s, xy[:, 1])
    return out
