"""The map build of ``realistic`` towns: stop lines and crosswalks placed as measured on real Lanelet2 maps.

Roads and junction connectors are built as for the other styles (roadmap.py, junctions.py); what differs is each
approach's stop line, drawn from the distributions in styles.py (measured by tools/map_stats.py):

- setback: 18 % of the lines sit 0.07-13 m before their approach lanelets' end (the lanelets and their lane
  lines go on past the line to the junction), the rest at the end;
- skew: where the road meets a through road at 9 degrees or more off perpendicular (bowed roads, see towns.py),
  the line runs parallel to that road (9-38 degrees off perpendicular); elsewhere it is turned by a small angle
  drawn from the real lines under 9 degrees;
- lanes: one line spans all lanes of the approach, or (30 % of multi-lane approaches) one line per lane, the
  lines touching end to end, each the ref_line of its own regulatory element (one signal per approach);
- crosswalks: 17 % of the approaches have a zebra 0.9-9.5 m beyond the line (clear of the junction box).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from shapely.geometry import LineString, MultiPoint, Point

from mapcheck.hdmap.model import Lanelet
from mapcheck.sim.control import _crosswalk
from mapcheck.sim.junctions import build_junction, feed_exit_lanes
from mapcheck.sim.osm_writer import OsmBuilder
from mapcheck.sim.roadmap import RoadMap, StopRec, _arclen, _Arm, _arms, _clearance_m, _unit, build_road
from mapcheck.sim.styles import (
    REAL_CROSSWALK_GAP_M,
    REAL_P_CROSSWALK,
    REAL_P_SETBACK,
    REAL_P_SPLIT,
    REAL_SETBACK_M,
    REAL_SKEW_MAX_DEG,
    REAL_SKEW_MIN_DEG,
    REAL_SMALL_SKEW_DEG,
    inverse_cdf,
)
from mapcheck.sim.towns import Network
from mapcheck.typing import FloatArray

MIN_GAP_M = 6.0  # free lane left between the lines (and crosswalks) at a road's two ends


@dataclass
class LinePlan:
    """Where an approach's stop line goes (distances along the road from the junction node)."""

    setback_m: float = 0.0  # from the line's leading end back from the approach lanelets' end
    skew_deg: float = 0.0  # signed rotation of the line from perpendicular to the lane
    split: bool = False  # one line per lane, touching end to end
    gap_m: float = 0.0  # crosswalk gap beyond the line (0: no crosswalk)
    lead_m: float = 0.0  # how far the skew sets the line's trailing end behind its leading end
    crosswalk_near_m: float = 0.0  # the crosswalk's near edge


def build_roadmap_realistic(net: Network, rng: np.random.Generator) -> RoadMap:
    """Every road, junction, stop line and crosswalk of a realistic town as Lanelet2 primitives."""
    rm = RoadMap(OsmBuilder())
    arms = _arms(net)
    plans = _plan(net, arms, rng)
    setback = {(arm.road.id, arm.at_a): arm.setback_m for jarms in arms.values() for arm in jarms}
    for road in net.roads:
        length = float(_arclen(road.centerline_m)[-1])
        build_road(rm, road, setback[(road.id, True)], length - setback[(road.id, False)], road.a, road.b)
    for jid in net.intersections():
        build_junction(rm, jid, net.junctions[jid].xy_m)
        feed_exit_lanes(rm, jid)
    for jid in net.intersections():
        control = net.junctions[jid].control
        if control != "none":
            _keep_grouped(rm, jid, arms[jid], plans)
        for arm in sorted(arms[jid], key=lambda a: a.road.id):
            plan = plans[(arm.road.id, arm.at_a)]
            cw = _crosswalk(rm, jid, replace(arm, base_m=plan.crosswalk_near_m - 0.5)) if arm.crosswalk_w_m else 0
            if control != "none":
                _stop_lines(rm, jid, arm, control, cw, plan)
    return rm


def layout_skew_deg(arm: _Arm, jarms: list[_Arm]) -> float:
    """Signed angle (deg) from perpendicular to the arm to the through road its two neighbours form (0: none)."""
    a = math.atan2(float(arm.dir_xy[1]), float(arm.dir_xy[0]))
    rel = sorted(((math.atan2(float(o.dir_xy[1]), float(o.dir_xy[0])) - a) % (2 * math.pi), k)
                 for k, o in enumerate(jarms) if o is not arm)
    if len(rel) < 2:
        return 0.0
    left, right = jarms[rel[0][1]].dir_xy, jarms[rel[-1][1]].dir_xy
    if float(np.dot(left, right)) > math.cos(math.radians(150)):
        return 0.0  # the neighbours do not form a through road (a T-junction's through arm)
    c = _unit(left - right)
    v0 = np.array([-arm.dir_xy[1], arm.dir_xy[0]])  # left -> right across the approach
    th = math.atan2(float(v0[0] * c[1] - v0[1] * c[0]), float(np.dot(v0, c)))
    return math.degrees((th + math.pi / 2) % math.pi - math.pi / 2)


def _plan(net: Network, arms: dict[int, list[_Arm]], rng: np.random.Generator) -> dict[tuple[int, bool], LinePlan]:
    """A line plan per arm; sets each arm's base, lanelet-end setback and crosswalk width."""
    plans: dict[tuple[int, bool], LinePlan] = {}
    for jid, jarms in arms.items():
        for arm in jarms:
            plans[(arm.road.id, arm.at_a)] = LinePlan()
        if net.junctions[jid].boundary or len(jarms) < 3:
            continue
        controlled = net.junctions[jid].control != "none"
        for arm in jarms:
            arm.base_m = _clearance_m(arm, jarms)
            u = rng.random(size=6)
            plan = plans[(arm.road.id, arm.at_a)]
            plan.setback_m = inverse_cdf(float(u[1]), REAL_SETBACK_M) if u[0] < REAL_P_SETBACK else 0.0
            skew = layout_skew_deg(arm, jarms)
            if abs(skew) >= REAL_SKEW_MIN_DEG:
                plan.skew_deg = math.copysign(min(abs(skew), REAL_SKEW_MAX_DEG), skew)
            else:
                plan.skew_deg = inverse_cdf(float(u[2]), REAL_SMALL_SKEW_DEG) * (1.0 if u[3] < 0.5 else -1.0)
            n_in = arm.road.n_bwd if arm.at_a else arm.road.n_fwd
            if not n_in:  # an exit-only arm (a one-way street leaving): no line, a crosswalk just off the box
                plan.setback_m, plan.skew_deg = 0.0, 0.0
            plan.split = n_in >= 2 and bool(rng.random() < REAL_P_SPLIT)
            plan.lead_m = 0.5 * n_in * arm.road.lane_w_m * math.tan(math.radians(abs(plan.skew_deg)))
            if controlled and u[4] < REAL_P_CROSSWALK:
                plan.gap_m = inverse_cdf(float(u[5]), REAL_CROSSWALK_GAP_M) if n_in else 1.0
                arm.crosswalk_w_m = float(rng.uniform(3.0, 4.0))
    approaches = [(a, plans[(a.road.id, a.at_a)]) for j, ja in arms.items() if net.junctions[j].control != "none"
                  and len(ja) >= 3 for a in ja if (a.road.n_bwd if a.at_a else a.road.n_fwd)]
    if approaches and not any(a.crosswalk_w_m for a, _ in approaches):
        arm, plan = approaches[int(rng.integers(len(approaches)))]
        arm.crosswalk_w_m, plan.gap_m = 3.5, 1.0
    for road in net.roads:
        _fit(road_len=float(_arclen(road.centerline_m)[-1]), ends=[(a, plans[(a.road.id, a.at_a)]) for ja in
             arms.values() for a in ja if a.road is road])
    return plans


def _place(arm: _Arm, plan: LinePlan) -> float:
    """Set the arm's lanelet-end setback and the crosswalk's near edge; returns the trailing end of the line."""
    front = arm.base_m + plan.setback_m  # the line's leading end
    if arm.crosswalk_w_m:
        front = max(front, arm.base_m + 0.5 + arm.crosswalk_w_m + plan.gap_m)
        plan.crosswalk_near_m = front - plan.gap_m - arm.crosswalk_w_m
    arm.setback_m = front - plan.setback_m if arm.base_m else 0.0
    return front + 2 * plan.lead_m if arm.base_m else 0.0


def _fit(road_len: float, ends: list[tuple[_Arm, LinePlan]]) -> None:
    """Place both ends of a road; on short roads drop setbacks, then crosswalks, then skew until they fit."""
    for step in range(4):
        if sum(_place(a, p) for a, p in ends) <= road_len - MIN_GAP_M:
            return
        for a, p in ends:
            if step == 0:
                p.setback_m = 0.0
            elif step == 1:
                a.crosswalk_w_m, p.gap_m = 0.0, 0.0
            elif step == 2:
                p.skew_deg, p.lead_m = 0.0, 0.0


def reader_groups(rm: RoadMap, jid: int, lines: list[list[int]]) -> int:
    """Into how many intersections mapcheck's reader would group these stop lines (lanelet ids per line).

    Its rule (hdmap/intersections.py): lines whose stopped lanelets' successors (the connectors) touch or cross
    belong together.
    """
    succ: dict[int, list[LineString]] = {}
    for lt in rm.lanes:
        if lt.kind == "connector" and lt.junction == jid:
            centre = Lanelet(lt.id, lt.left_xy, lt.right_xy, 0, 0).centerline_m
            succ.setdefault(lt.left_nodes[0], []).append(LineString(centre))
    end = {lt.id: lt.left_nodes[-1] for lt in rm.lanes if lt.ends_at == jid}
    geoms = [[g for lid in line for g in succ.get(end[lid], [])] for line in lines]
    root = list(range(len(lines)))

    def find(i: int) -> int:
        while root[i] != i:
            i = root[i]
        return i

    for i in range(len(lines)):
        for j in range(i + 1, len(lines)):
            if find(i) != find(j) and any(a.intersects(b) for a in geoms[i] for b in geoms[j]):
                root[find(j)] = find(i)
    return len({find(i) for i in range(len(lines))})


def _keep_grouped(rm: RoadMap, jid: int, jarms: list[_Arm], plans: dict[tuple[int, bool], LinePlan]) -> None:
    """Draw split approaches as one line where a per-lane line would form an intersection of its own."""
    lanes = {a.road.id: sorted((lt for lt in rm.lanes if lt.ends_at == jid and lt.road_id == a.road.id),
                               key=lambda x: x.index) for a in jarms}
    units: list[list[int]] = []
    for a in sorted(jarms, key=lambda a: a.road.id):
        ids = [lt.id for lt in lanes[a.road.id]]
        units += [[i] for i in ids] if plans[(a.road.id, a.at_a)].split else [ids] if ids else []
    if reader_groups(rm, jid, units) > 1:
        for a in jarms:
            plans[(a.road.id, a.at_a)].split = False


def _frac(xy: FloatArray, f: float) -> FloatArray:
    """Point at fractional station index ``f`` of a polyline."""
    k = min(int(f), len(xy) - 2)
    return np.asarray(xy[k] + (f - k) * (xy[k + 1] - xy[k]), dtype=np.float64)


def line_points(bounds: list[FloatArray], setback_m: float, skew_deg: float) -> FloatArray | None:
    """Where the line crosses each bound (innermost left first), or None where it does not fit the lanelets.

    ``bounds``: the approach lanes' bounds in travel direction, all sampled at the same stations, ending at the
    lanelets' end. The line's leading end lies ``setback_m`` before that end.
    """
    left, right = bounds[0], bounds[-1]
    if any(len(b) != len(left) for b in bounds) or len(left) < 2:
        return None
    mid = 0.5 * (left + right)
    s = _arclen(mid)
    width = float(np.linalg.norm(right[-1] - left[-1]))
    lead = 0.5 * width * math.tan(math.radians(abs(skew_deg)))
    s_c = s[-1] - setback_m - lead
    if s_c - lead < 1.0:
        return None
    f = float(np.interp(s_c, s, np.arange(len(s), dtype=np.float64)))
    p_l, p_r = _frac(left, f), _frac(right, f)
    v0, th = _unit(p_r - p_l), math.radians(skew_deg)
    v = np.array([math.cos(th) * v0[0] - math.sin(th) * v0[1], math.sin(th) * v0[0] + math.cos(th) * v0[1]])
    centre = 0.5 * (p_l + p_r)
    seg = LineString([centre - v * (width + 5.0), centre + v * (width + 5.0)])
    out = []
    for b in bounds:  # each bound extended 1 m past its end, so a leading end at the lanelet end still hits it
        hit = seg.intersection(LineString(np.vstack([b, b[-1] + _unit(b[-1] - b[-2])])))
        pts = [hit] if isinstance(hit, Point) else list(hit.geoms) if isinstance(hit, MultiPoint) else []
        if not pts:
            return None
        best = min(pts, key=lambda p: p.distance(Point(*centre)))
        out.append((best.x, best.y))
    return np.array(out, dtype=np.float64)


def _stop_lines(rm: RoadMap, jid: int, arm: _Arm, control: str, crosswalk_id: int, plan: LinePlan) -> None:
    """The approach's stop line(s), their regulatory element(s) and one signal beside the approach."""
    lanes = sorted((lt for lt in rm.lanes if lt.ends_at == jid and lt.road_id == arm.road.id), key=lambda x: x.index)
    if not lanes:
        return
    bounds = [lanes[0].left_xy, *[lt.right_xy for lt in lanes]]
    pts = line_points(bounds, plan.setback_m, plan.skew_deg)
    if pts is None:
        pts = line_points(bounds, 0.0, 0.0)
    if pts is None:
        pts = np.array([lanes[0].left_xy[-1], *[lt.right_xy[-1] for lt in lanes]])
    along = _unit(pts[-1] - pts[0])
    out = np.array([-along[1], along[0]])  # travel direction
    side = pts[-1] + along * 1.6
    if control == "traffic_light":
        pos = side + out * 0.5
        xy = np.array([pos - along * 0.25, pos + along * 0.25])
        refers = rm.osm.add_way_xy(xy, {"type": "traffic_light", "subtype": "red_yellow_green", "height": "0.9"}, 4.0)
        tags = {"type": "regulatory_element", "subtype": "traffic_light"}
    else:
        pos = side
        refers = rm.osm.add_way_xy(np.array([pos - out * 0.3, pos + out * 0.3]), {"type": "traffic_sign",
                                                                                  "subtype": "de206"}, 2.0)
        tags = {"type": "regulatory_element", "subtype": "traffic_sign"}
    pieces = [(k, k + 1) for k in range(len(lanes))] if plan.split else [(0, len(lanes))]
    for i0, i1 in pieces:
        line_xy = np.array([pts[i0], pts[i1]])
        way = rm.osm.add_way_xy(line_xy, {"type": "stop_line"})
        reg = rm.osm.add_relation([("way", refers, "refers"), ("way", way, "ref_line")], tags)
        for lt in lanes[i0:i1]:
            rm.osm.relations[lt.id].members.append(("relation", reg, "regulatory_element"))
        rm.stops.append(StopRec(way, line_xy, jid, arm.road.id, [lt.id for lt in lanes[i0:i1]], reg, control,
                                crosswalk_id))
    rm.signals.append((np.asarray(pos, dtype=np.float64), control))
