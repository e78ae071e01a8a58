"""Road network -> Lanelet2 primitives: lanes, shared bounds, junction connectors, stop lines, crosswalks.

Conventions (see docs/simulator.md):

- Right-hand traffic. A road's forward lanes (a->b) lie right of its centerline, backward lanes left of it.
- Adjacent lanes share one bound way; between same-direction lanes ``line_thin dashed``, between opposite
  directions ``line_thin solid``, at the road edge ``curbstone high`` (``line_thin solid`` where a parking strip
  lies beyond). Bounds of junction connectors are ``virtual``.
- Lanelets of one lane along a road share end/start nodes, so Lanelet2's routing graph finds successors;
  junction connectors (straight / left / right, tag ``turn_direction``) start at the approach lanelet's end nodes
  and end at the exit lanelet's start nodes.
- A controlled junction has one stop line per approach, spanning all lanes of that approach (left bound end of
  the innermost lane to right bound end of the outermost lane) at the approach lanelets' end, on its own nodes;
  a ``traffic_light`` or ``traffic_sign`` regulatory element references it as ``ref_line`` and every approach
  lanelet references that element. (``realistic`` towns place their lines as measured on real maps: realistic.py.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from mapcheck.sim.osm_writer import OsmBuilder
from mapcheck.sim.towns import Network, Road
from mapcheck.typing import FloatArray

POCKET_M = 25.0  # full-width left-turn pocket length
TAPER_M = 15.0  # pocket taper length
PARKING_W_M = 2.2


@dataclass
class LaneRec:
    """A generated lanelet; bounds in travel direction."""

    id: int
    left_nodes: list[int]
    right_nodes: list[int]
    left_xy: FloatArray
    right_xy: FloatArray
    kind: str  # lane | pocket | taper | connector | crosswalk
    road_id: int = 0
    direction: str = ""  # fwd | bwd ("" for connectors and crosswalks)
    index: int = 0  # 0 = innermost lane; -1 = pocket
    ends_at: int = 0  # junction id whose approach this lanelet is (0: none)
    starts_at: int = 0  # junction id this lanelet leaves (0: none)
    junction: int = 0  # for connectors and crosswalks
    turn: str = ""


@dataclass
class StopRec:
    """A generated stop line and its regulatory element."""

    way_id: int
    xy_m: FloatArray
    junction: int
    road_id: int
    lanelet_ids: list[int]
    regulatory_element_id: int
    control: str
    crosswalk_id: int = 0  # crosswalk lanelet just beyond the line (0: none)


@dataclass
class CrosswalkRec:
    """A zebra crossing: lanelet id, centre line across the road and its width along the road."""

    lanelet_id: int
    junction: int
    center_xy_m: FloatArray  # (2, 2) across the road, curb to curb
    width_m: float
    path_xy_m: FloatArray  # (2, 2) pedestrian path, extended onto the sidewalks


@dataclass
class RoadMap:
    """The true HD map as built, plus what the scene needs."""

    osm: OsmBuilder
    lanes: list[LaneRec] = field(default_factory=list)
    stops: list[StopRec] = field(default_factory=list)
    crosswalks: list[CrosswalkRec] = field(default_factory=list)
    junction_polys: dict[int, FloatArray] = field(default_factory=dict)
    parking_polys: list[FloatArray] = field(default_factory=list)
    parking_lines: list[FloatArray] = field(default_factory=list)  # strip centrelines, for parked cars
    median_polys: list[FloatArray] = field(default_factory=list)  # raised grass medians
    signals: list[tuple[FloatArray, str]] = field(default_factory=list)  # (xy, traffic_light|traffic_sign)


def _cross(a: FloatArray, b: FloatArray) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


def _unit(v: FloatArray) -> FloatArray:
    return np.asarray(v / max(float(np.hypot(v[0], v[1])), 1e-12), dtype=np.float64)


def _arclen(xy: FloatArray) -> FloatArray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])


def _interp(xy: FloatArray, s_src: FloatArray, s: FloatArray) -> FloatArray:
    return np.column_stack([np.interp(s, s_src, xy[:, 0]), np.interp(s, s_src, xy[:, 1])])


def _half_widths(r: Road) -> tuple[float, float]:
    """(right of centerline, left of centerline) carriageway half widths, no parking."""
    return r.median_m / 2 + r.n_fwd * r.lane_w_m, r.median_m / 2 + r.n_bwd * r.lane_w_m


@dataclass
class _Arm:
    road: Road
    at_a: bool  # the road's a end is at this junction
    dir_xy: FloatArray  # unit direction leaving the junction
    setback_m: float = 0.0
    base_m: float = 0.0
    crosswalk_w_m: float = 0.0


def _arms(net: Network) -> dict[int, list[_Arm]]:
    arms: dict[int, list[_Arm]] = {j: [] for j in net.junctions}
    for r in net.roads:
        s = _arclen(r.centerline_m)
        p6a = _interp(r.centerline_m, s, np.array([min(6.0, s[-1])]))[0]
        p6b = _interp(r.centerline_m, s, np.array([max(s[-1] - 6.0, 0.0)]))[0]
        arms[r.a].append(_Arm(r, True, _unit(p6a - r.centerline_m[0])))
        arms[r.b].append(_Arm(r, False, _unit(p6b - r.centerline_m[-1])))
    return arms


def _clearance_m(arm: _Arm, jarms: list[_Arm]) -> float:
    """How far from the junction node the arm's lanes must end to clear the other roads' carriageways."""
    need = 5.0
    hw_self = max(_half_widths(arm.road))
    for other in jarms:
        if other is arm:
            continue
        cos_t = float(np.clip(np.dot(arm.dir_xy, other.dir_xy), -1.0, 1.0))
        theta = math.acos(cos_t)
        if theta > math.radians(150):
            continue
        hw_o = max(_half_widths(other.road))
        need = max(need, (hw_o + hw_self * abs(cos_t)) / max(math.sin(theta), 0.3))
    return need + 1.5


def _setbacks(net: Network, arms: dict[int, list[_Arm]], rng: np.random.Generator) -> None:
    for jid, jarms in arms.items():
        if net.junctions[jid].boundary or len(jarms) < 3:
            continue
        for arm in jarms:
            arm.base_m = _clearance_m(arm, jarms)
            if net.junctions[jid].control != "none" and rng.random() < 0.35:
                arm.crosswalk_w_m = float(rng.uniform(3.0, 4.0))
            arm.setback_m = arm.base_m + (arm.crosswalk_w_m + 1.5 if arm.crosswalk_w_m else 0.0)
    controlled = [a for j, ja in arms.items() if net.junctions[j].control != "none" and len(ja) >= 3 for a in ja]
    if controlled and not any(a.crosswalk_w_m for a in controlled):
        a = controlled[int(rng.integers(len(controlled)))]
        a.crosswalk_w_m = 3.5
        a.setback_m = a.base_m + a.crosswalk_w_m + 1.5


class _RoadBuilder:
    """Builds one road's lanelets over a shared s grid so that nodes and bounds are shared."""

    def __init__(self, rm: RoadMap, road: Road, s0: float, s1: float) -> None:
        self.rm, self.road = rm, road
        cl = road.centerline_m
        s_src = _arclen(cl)
        self.length_m = s1 - s0
        cuts = [0.0]
        P, T, L = POCKET_M, TAPER_M, self.length_m
        if road.pocket_bwd and L < P + T + 12:
            road.pocket_bwd = False
        if road.pocket_fwd and L < P + T + 12 + (P + T if road.pocket_bwd else 0.0):
            road.pocket_fwd = False
        if road.pocket_bwd:
            cuts += [P, P + T]
        if road.pocket_fwd:
            cuts += [L - P - T, L - P]
        cuts.append(L)
        cuts = [round(c, 4) for c in cuts]
        self.cuts = cuts
        inner = s_src[(s_src > s0 + 0.5) & (s_src < s1 - 0.5)] - s0
        taper_pts = (
            [c0 + f * T for c0 in cuts for f in (0.25, 0.5, 0.75)] if (road.pocket_bwd or road.pocket_fwd) else []
        )
        grid = np.unique(np.round(np.concatenate([inner, cuts, taper_pts]), 4))
        self.s = grid[(grid >= 0) & (grid <= cuts[-1])]
        self.length_m = cuts[-1]
        self.c = _interp(cl, s_src, self.s + s0)
        tang = np.gradient(self.c, self.s, axis=0)
        tang /= np.linalg.norm(tang, axis=1, keepdims=True)
        self.n = np.column_stack([-tang[:, 1], tang[:, 0]])
        self.node_ids: dict[tuple[int, float], int] = {}

    def node(self, k: int, off: float) -> int:
        key = (k, round(off, 3))
        if key not in self.node_ids:
            p = self.c[k] + off * self.n[k]
            self.node_ids[key] = self.rm.osm.add_node(float(p[0]), float(p[1]))
        return self.node_ids[key]

    def point(self, k: int, off: float) -> FloatArray:
        return np.asarray(self.c[k] + off * self.n[k], dtype=np.float64)

    def ks(self, s0: float, s1: float) -> list[int]:
        return [int(k) for k in np.nonzero((self.s >= s0 - 1e-6) & (self.s <= s1 + 1e-6))[0]]


def _region_lanes(r: Road, name: str) -> list[tuple[str, float, float, str, int]]:
    """(direction, left offset, right offset, kind, index) of the constant-offset lanes of a region."""
    m, w = r.median_m, r.lane_w_m
    out: list[tuple[str, float, float, str, int]] = []
    for k in range(r.n_fwd):
        out.append(("fwd", -(m / 2 + k * w), -(m / 2 + (k + 1) * w), "lane", k))
    for k in range(r.n_bwd):
        out.append(("bwd", m / 2 + k * w, m / 2 + (k + 1) * w, "lane", k))
    if name == "pocket_b":
        out.append(("fwd", m / 2, -m / 2, "pocket", -1))
    if name == "pocket_a":
        out.append(("bwd", -m / 2, m / 2, "pocket", -1))
    return out


def _line_type(off: float, lanes: list[tuple[str, float, float, str, int]], r: Road) -> dict[str, str]:
    above = [d for d, lo, hi, _, _ in lanes if abs(min(lo, hi) - off) < 1e-6]
    below = [d for d, lo, hi, _, _ in lanes if abs(max(lo, hi) - off) < 1e-6]
    if above and below:
        return {"type": "line_thin", "subtype": "dashed" if above[0] == below[0] else "solid"}
    hw_r, hw_l = _half_widths(r)
    if (abs(off - hw_l) < 1e-6 and r.parking_left) or (abs(off + hw_r) < 1e-6 and r.parking_right):
        return {"type": "line_thin", "subtype": "solid"}
    return {"type": "curbstone", "subtype": "high"}


def _lanelet_tags(r: Road | None, turn: str = "") -> dict[str, str]:
    tags = {"type": "lanelet", "subtype": "road", "location": "urban", "one_way": "yes", "participant:vehicle": "yes"}
    tags["speed_limit"] = "50" if r is None or r.kind == "arterial" else "30"
    if turn:
        tags["turn_direction"] = turn
    return tags


def build_road(rm: RoadMap, road: Road, s0: float, s1: float, ja: int, jb: int) -> None:
    """Lanelets of one road trimmed to arc length [s0, s1] of its centerline."""
    b = _RoadBuilder(rm, road, s0, s1)
    P, T, L = POCKET_M, TAPER_M, b.cuts[-1]
    names = []
    for c0, c1 in zip(b.cuts[:-1], b.cuts[1:], strict=True):
        if road.pocket_bwd and abs(c1 - P) < 1e-3 and c0 == 0.0:
            names.append("pocket_a")
        elif road.pocket_bwd and abs(c0 - P) < 1e-3:
            names.append("taper_a")
        elif road.pocket_fwd and abs(c1 - L) < 1e-3 and abs(c0 - (L - P)) < 1e-3:
            names.append("pocket_b")
        elif road.pocket_fwd and abs(c1 - (L - P)) < 1e-3:
            names.append("taper_b")
        else:
            names.append("middle")
    nreg = len(names)
    for ri, (name, c0, c1) in enumerate(zip(names, b.cuts[:-1], b.cuts[1:], strict=True)):
        ks = b.ks(c0, c1)
        lanes = _region_lanes(road, name)
        ways: dict[float, tuple[int, list[int]]] = {}
        for off in sorted({round(o, 6) for _, lo, hi, _, _ in lanes for o in (lo, hi)}):
            order = ks if off <= 1e-9 else ks[::-1]
            nodes = [b.node(k, off) for k in order]
            ways[off] = (rm.osm.add_way(nodes, _line_type(off, lanes, road)), order)
        for direction, lo, hi, kind, idx in lanes:
            order = ks if direction == "fwd" else ks[::-1]
            lw, rw = ways[round(lo, 6)][0], ways[round(hi, 6)][0]
            lid = rm.osm.add_relation([("way", lw, "left"), ("way", rw, "right")], _lanelet_tags(road))
            rec = LaneRec(
                lid,
                [b.node(k, lo) for k in order],
                [b.node(k, hi) for k in order],
                np.array([b.point(k, lo) for k in order]),
                np.array([b.point(k, hi) for k in order]),
                kind,
                road.id,
                direction,
                idx,
            )
            last, first = ri == nreg - 1, ri == 0
            if direction == "fwd":
                rec.ends_at, rec.starts_at = (jb if last else 0), (ja if first else 0)
            else:
                rec.ends_at, rec.starts_at = (ja if first else 0), (jb if last else 0)
            rm.lanes.append(rec)
        if name in ("taper_a", "taper_b"):
            _taper(rm, b, road, ks, name)
    if road.parking_right or road.parking_left:
        hw_r, hw_l = _half_widths(road)
        ks = b.ks(8.0, L - 8.0)
        if len(ks) >= 2:
            for on, off_in, sign in ((road.parking_right, -hw_r, -1.0), (road.parking_left, hw_l, 1.0)):
                if on:
                    inner = np.array([b.point(k, off_in) for k in ks])
                    outer = np.array([b.point(k, off_in + sign * PARKING_W_M) for k in ks])
                    rm.parking_polys.append(np.concatenate([inner, outer[::-1]]))
                    rm.parking_lines.append(np.array([b.point(k, off_in + sign * PARKING_W_M / 2) for k in ks]))
    if road.median_m > 1.0:
        m0 = (P + T if road.pocket_bwd else 0.0) + 1.0
        m1 = L - (P + T if road.pocket_fwd else 0.0) - 1.0
        ks = b.ks(m0, m1)
        if len(ks) >= 2:
            half = road.median_m / 2 - 0.4
            rm.median_polys.append(np.array([b.point(k, half) for k in ks] + [b.point(k, -half) for k in ks[::-1]]))


def _taper(rm: RoadMap, b: _RoadBuilder, road: Road, ks: list[int], name: str) -> None:
    m, w = road.median_m, road.lane_w_m
    s0, s1 = b.s[ks[0]], b.s[ks[-1]]
    f = (b.s[ks] - s0) / max(s1 - s0, 1e-9)
    f = f * f * (3 - 2 * f)  # smoothstep
    if name == "taper_b":  # forward traffic drifts from lane 0 into the median
        left = -m / 2 + f * m
        right = -(m / 2 + w) + f * w
        order = list(range(len(ks)))
        direction = "fwd"
    else:  # backward traffic, travelling towards decreasing s
        left = -m / 2 + f * m
        right = m / 2 + f * w
        order = list(range(len(ks)))[::-1]
        direction = "bwd"
    node_l, node_r = [], []
    for i in order:
        k = ks[i]
        end = i in (0, len(ks) - 1)
        node_l.append(b.node(k, float(left[i])) if end else rm.osm.add_node(*b.point(k, float(left[i]))))
        node_r.append(b.node(k, float(right[i])) if end else rm.osm.add_node(*b.point(k, float(right[i]))))
    lw = rm.osm.add_way(node_l, {"type": "virtual"})
    rw = rm.osm.add_way(node_r, {"type": "virtual"})
    lid = rm.osm.add_relation([("way", lw, "left"), ("way", rw, "right")], _lanelet_tags(road))
    rm.lanes.append(LaneRec(lid, node_l, node_r, rm.osm.way_xy(lw), rm.osm.way_xy(rw), "taper", road.id, direction, -1))
