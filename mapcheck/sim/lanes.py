"""The lane graph and lane paths the simulated agents drive on.

``LaneGraph`` holds the map's road lanelets with centerlines resampled at ``PATH_STEP_M``, their successors and
predecessors, the stop controls (sign or light) at the ends of approach lanelets, each intersection's through
lanelets, the fixed two-group light cycle and the lanelets whose centrelines cross. ``LanePath`` is a growing
chain of lanelets: pose, curvature-limited speed and stop lines by arc length.
"""

from __future__ import annotations

import heapq
import math
import zlib
from dataclasses import dataclass, field

import numpy as np
import shapely
from shapely import STRtree
from shapely.geometry import LineString, Point

from mapcheck.hdmap.model import HDMap
from mapcheck.typing import FloatArray

PATH_STEP_M = 0.5  # paths are resampled at this arc-length step
LIGHT_CYCLE_S = 40.0
_GREEN_S, _YELLOW_S = 16.0, 3.0  # per group; the rest of the half cycle is all-red


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


@dataclass(frozen=True)
class StopControl:
    """A stop line at the end of a lanelet: where (``s_local_m`` along the lanelet) and how it rules."""

    lanelet_id: int
    stop_line_id: int  # -1 for an implicit stop line (regulatory element without ref_line)
    kind: str  # sign | light
    s_local_m: float
    intersection_id: str
    group: int = 0  # traffic-light group (0 or 1)


@dataclass
class LaneGraph:
    """Road lanelets with resampled centerlines, successors, and the stop controls at their ends."""

    centerlines: dict[int, FloatArray]
    lengths: dict[int, float]
    successors: dict[int, tuple[int, ...]]
    predecessors: dict[int, tuple[int, ...]]
    controls: dict[int, StopControl]
    internal: dict[str, frozenset[int]]  # intersection id -> its through lanelets (successors of approaches)
    light_offset_s: dict[str, float] = field(default_factory=dict)
    conflicts: dict[int, frozenset[int]] = field(default_factory=dict)  # lanelets whose centrelines cross

    @classmethod
    def from_map(cls, hdmap: HDMap, seed: int = 0) -> LaneGraph:
        """Build from an HDMap: road lanelets only; controls from stop lines and implicit stop lines."""
        road = {lid: lt for lid, lt in hdmap.lanelets.items() if lt.is_road}
        cl = {lid: _resample(lt.centerline_m, PATH_STEP_M) for lid, lt in road.items()}
        lengths = {lid: float(PATH_STEP_M * (len(c) - 1)) for lid, c in cl.items()}
        succ = {lid: tuple(s for s in lt.successors if s in road) for lid, lt in road.items()}
        pred: dict[int, list[int]] = {lid: [] for lid in road}
        for lid, ss in succ.items():
            for s in ss:
                pred[s].append(lid)
        controls: dict[int, StopControl] = {}
        for sl in hdmap.stop_line_list():
            kind = "sign"
            for rid in sl.regulatory_element_ids:
                reg = hdmap.regulatory_elements.get(rid)
                if reg is not None and reg.subtype == "traffic_light":
                    kind = "light"
            for lid in sl.lanelet_ids:
                if lid in cl and lid not in controls:
                    s_loc = _line_s(LineString(cl[lid]), sl.geometry, sl.midpoint_m)
                    controls[lid] = StopControl(lid, sl.id, kind, s_loc, sl.intersection_id or f"sl{sl.id}")
        for imp in hdmap.implicit_stop_lines:
            if imp.lanelet_id in cl and imp.lanelet_id not in controls:
                reg = hdmap.regulatory_elements.get(imp.regulatory_element_id)
                kind = "light" if reg is not None and reg.subtype == "traffic_light" else "sign"
                controls[imp.lanelet_id] = StopControl(
                    imp.lanelet_id, -1, kind, lengths[imp.lanelet_id], f"reg{imp.regulatory_element_id}"
                )
        # light groups by heading axis, through lanelets per intersection
        by_int: dict[str, list[StopControl]] = {}
        for c in controls.values():
            by_int.setdefault(c.intersection_id, []).append(c)
        internal: dict[str, frozenset[int]] = {}
        offsets: dict[str, float] = {}
        for iid, cs in by_int.items():
            cs.sort(key=lambda c: (c.stop_line_id, c.lanelet_id))
            ref = _heading_end(cl[cs[0].lanelet_id])
            for c in cs:
                d = (_heading_end(cl[c.lanelet_id]) - ref) % math.pi
                group = 0 if (d < math.pi / 4 or d > 3 * math.pi / 4) else 1
                controls[c.lanelet_id] = StopControl(c.lanelet_id, c.stop_line_id, c.kind, c.s_local_m, iid, group)
            internal[iid] = frozenset(s for c in cs for s in succ.get(c.lanelet_id, ()))
            offsets[iid] = (zlib.crc32(f"{seed}:{iid}".encode()) % 1000) / 1000.0 * LIGHT_CYCLE_S
        return cls(cl, lengths, succ, {k: tuple(v) for k, v in pred.items()}, controls, internal, offsets,
                   centerline_crossings(cl))

    def light_state(self, control: StopControl, t_s: float) -> str:
        """The light (green | yellow | red) of a light-controlled approach at sim time ``t_s``."""
        phase = (t_s + self.light_offset_s.get(control.intersection_id, 0.0)) % LIGHT_CYCLE_S
        phase -= control.group * LIGHT_CYCLE_S / 2
        phase %= LIGHT_CYCLE_S
        if phase < _GREEN_S:
            return "green"
        return "yellow" if phase < _GREEN_S + _YELLOW_S else "red"

    def shortest_path(self, start: int, goals: set[int]) -> list[int] | None:
        """Lanelet ids from ``start`` to the nearest of ``goals`` (Dijkstra over successors; by length)."""
        dist = {start: 0.0}
        prev: dict[int, int] = {}
        heap = [(0.0, start)]
        while heap:
            d, u = heapq.heappop(heap)
            if d > dist.get(u, math.inf):
                continue
            if u in goals and u != start:
                path = [u]
                while path[-1] != start:
                    path.append(prev[path[-1]])
                return path[::-1]
            for v in self.successors.get(u, ()):
                nd = d + self.lengths[v]
                if nd < dist.get(v, math.inf):
                    dist[v], prev[v] = nd, u
                    heapq.heappush(heap, (nd, v))
        return None


def centerline_crossings(centerlines: dict[int, FloatArray]) -> dict[int, frozenset[int]]:
    """Pairs of lanelets whose centrelines cross (paths through a junction that conflict)."""
    ids = sorted(centerlines)
    if not ids:
        return {}
    lines = [LineString(centerlines[i]) for i in ids]
    tree = STRtree(lines)
    a, b = tree.query(lines, predicate="crosses")
    out: dict[int, set[int]] = {}
    for i, j in zip(a.tolist(), b.tolist(), strict=True):
        if i != j:
            out.setdefault(ids[i], set()).add(ids[j])
    return {k: frozenset(v) for k, v in out.items()}


def _line_s(centre: LineString, line: LineString, mid: FloatArray) -> float:
    """Arc length along a lanelet centreline of its stop line.

    The projection of the line's midpoint, unless the line crosses the centreline more than 5 cm from there
    (a line across several lanes, or skewed): then the crossing.
    """
    s_mid = float(centre.project(Point(*mid)))
    hits = shapely.get_coordinates(centre.intersection(line))
    if not len(hits):
        return s_mid
    s_hit = min((float(centre.project(Point(*p))) for p in hits), key=lambda s: abs(s - s_mid))
    return s_hit if abs(s_hit - s_mid) > 0.05 else s_mid


def _heading_end(c: FloatArray) -> float:
    d = c[-1] - c[max(len(c) - 3, 0)]
    return math.atan2(float(d[1]), float(d[0]))


def _resample(xy: FloatArray, step: float) -> FloatArray:
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(int(round(s[-1] / step)), 1)
    t = np.linspace(0.0, s[-1], n + 1)
    return np.column_stack([np.interp(t, s, xy[:, 0]), np.interp(t, s, xy[:, 1])])


class LanePath:
    """A growing chain of lanelets resampled at ``PATH_STEP_M``: pose, curvature and stop controls by arc length."""

    def __init__(self, graph: LaneGraph, first: int) -> None:
        self.graph = graph
        self.lanelets: list[int] = []
        self.starts_m: list[float] = []
        self._chunks: list[FloatArray] = []
        self.xy = np.zeros((0, 2))
        self.v_curve = np.zeros(0)
        self.stops: list[tuple[float, StopControl]] = []  # (s of the line along the path, control)
        self.closed = False  # no lanelet will follow: whoever drives it stops at its end
        self.extend(first)

    @property
    def length_m(self) -> float:
        """Arc length of the whole chain."""
        return PATH_STEP_M * max(len(self.xy) - 1, 0)

    def extend(self, lanelet_id: int) -> None:
        """Append a lanelet (its centerline starts where the previous one ends)."""
        c = self.graph.centerlines[lanelet_id]
        start = self.length_m
        self.lanelets.append(lanelet_id)
        self.starts_m.append(start)
        self._chunks.append(c if not self._chunks else c[1:])
        self.xy = np.concatenate(self._chunks)
        ctrl = self.graph.controls.get(lanelet_id)
        if ctrl is not None:
            s_line = start + ctrl.s_local_m
            last = self.stops[-1] if self.stops else None
            if last is None or last[1].stop_line_id != ctrl.stop_line_id or abs(last[0] - s_line) > 2.0:
                self.stops.append((s_line, ctrl))  # one line referenced by two lanelets counts once
        # curvature-limited speed (lateral acceleration 2 m/s^2) from heading change over +-2 m
        yaw = np.unwrap(np.arctan2(np.gradient(self.xy[:, 1]), np.gradient(self.xy[:, 0])))
        k = 4
        dyaw = np.abs(yaw[np.minimum(np.arange(len(yaw)) + k, len(yaw) - 1)] - yaw[np.maximum(np.arange(len(yaw)) - k,
                                                                                              0)])
        kappa = dyaw / (2 * k * PATH_STEP_M)
        self.v_curve = np.sqrt(2.0 / np.maximum(kappa, 1e-4))

    def lanelet_at(self, s_m: float) -> int:
        """The lanelet under arc length ``s_m``."""
        i = int(np.searchsorted(self.starts_m, s_m, side="right")) - 1
        return self.lanelets[max(i, 0)]

    def pose_at(self, s_m: float) -> tuple[float, float, float]:
        """(x, y, yaw) at arc length ``s_m`` (clamped to the path)."""
        n = len(self.xy)
        f = min(max(s_m / PATH_STEP_M, 0.0), n - 1.0)
        i = min(int(f), n - 2)
        t = f - i
        p = self.xy[i] * (1 - t) + self.xy[i + 1] * t
        a, b = self.xy[max(i - 2, 0)], self.xy[min(i + 3, n - 1)]
        return float(p[0]), float(p[1]), math.atan2(float(b[1] - a[1]), float(b[0] - a[0]))

    def speed_limit(self, s_m: float, v_max: float, decel: float, horizon_m: float = 80.0) -> float:
        """Highest speed at ``s_m`` from which every curve within ``horizon_m`` can be taken at ``decel``."""
        i0 = int(max(s_m, 0.0) / PATH_STEP_M)
        i1 = min(i0 + int(horizon_m / PATH_STEP_M), len(self.v_curve))
        if i0 >= i1:
            return v_max
        dist = np.arange(i1 - i0) * PATH_STEP_M
        return float(min(v_max, np.min(np.sqrt(self.v_curve[i0:i1] ** 2 + 2 * decel * dist))))
