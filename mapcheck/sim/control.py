"""Junction control and the whole map build: stop lines, regulatory elements, signs, lights and crosswalks."""

from __future__ import annotations

import numpy as np

from mapcheck.sim.junctions import build_junction
from mapcheck.sim.osm_writer import OsmBuilder
from mapcheck.sim.roadmap import (
    CrosswalkRec,
    LaneRec,
    RoadMap,
    StopRec,
    _arclen,
    _Arm,
    _arms,
    _half_widths,
    _interp,
    _setbacks,
    _unit,
    build_road,
)
from mapcheck.sim.towns import Network
from mapcheck.typing import FloatArray


def build_roadmap(net: Network, rng: np.random.Generator) -> RoadMap:
    """Every road, junction, stop line and crosswalk of a network as Lanelet2 primitives."""
    rm = RoadMap(OsmBuilder())
    arms = _arms(net)
    _setbacks(net, arms, rng)
    setback: dict[tuple[int, bool], float] = {}
    for jarms in arms.values():
        for arm in jarms:
            setback[(arm.road.id, arm.at_a)] = arm.setback_m
    for road in net.roads:
        length = float(_arclen(road.centerline_m)[-1])
        build_road(rm, road, setback[(road.id, True)], length - setback[(road.id, False)], road.a, road.b)
    for jid in net.intersections():
        build_junction(rm, jid, net.junctions[jid].xy_m)
    for jid in net.intersections():
        control = net.junctions[jid].control
        for arm in sorted(arms[jid], key=lambda a: a.road.id):
            cw = _crosswalk(rm, jid, arm) if arm.crosswalk_w_m > 0 else 0
            if control != "none":
                _stop_line(rm, jid, arm, control, cw)
    return rm


def _approach(rm: RoadMap, jid: int, road_id: int) -> list[LaneRec]:
    return sorted((lt for lt in rm.lanes if lt.ends_at == jid and lt.road_id == road_id), key=lambda x: x.index)


def _stop_line(rm: RoadMap, jid: int, arm: _Arm, control: str, crosswalk_id: int) -> None:
    lanes = _approach(rm, jid, arm.road.id)
    if not lanes:
        return
    p_left, p_right = lanes[0].left_xy[-1], lanes[-1].right_xy[-1]
    xy = np.array([p_left, p_right])
    way = rm.osm.add_way_xy(xy, {"type": "stop_line"})
    along = _unit(p_right - p_left)
    out = np.array([-along[1], along[0]])  # travel direction: the left->right chord turned left
    side = p_right + along * 1.6  # roadside, right of the approach
    if control == "traffic_light":
        pos = side + out * 0.5
        tl_xy = np.array([pos - along * 0.25, pos + along * 0.25])
        refers = rm.osm.add_way_xy(
            tl_xy, {"type": "traffic_light", "subtype": "red_yellow_green", "height": "0.9"}, 4.0
        )
        reg_tags = {"type": "regulatory_element", "subtype": "traffic_light"}
    else:
        pos = side
        sg_xy = np.array([pos - out * 0.3, pos + out * 0.3])
        refers = rm.osm.add_way_xy(sg_xy, {"type": "traffic_sign", "subtype": "de206"}, 2.0)
        reg_tags = {"type": "regulatory_element", "subtype": "traffic_sign"}
    reg = rm.osm.add_relation([("way", refers, "refers"), ("way", way, "ref_line")], reg_tags)
    for lt in lanes:
        rm.osm.relations[lt.id].members.append(("relation", reg, "regulatory_element"))
    rm.signals.append((np.asarray(pos, dtype=np.float64), control))
    rm.stops.append(StopRec(way, xy, jid, arm.road.id, [lt.id for lt in lanes], reg, control, crosswalk_id))


def _crosswalk(rm: RoadMap, jid: int, arm: _Arm) -> int:
    """A zebra crossing between the junction box and the arm's stop line; returns the crosswalk lanelet id."""
    road = arm.road
    cl = road.centerline_m if arm.at_a else road.centerline_m[::-1]
    s = _arclen(cl)
    d_near = arm.base_m + 0.5
    d_far = d_near + arm.crosswalk_w_m
    d_mid = 0.5 * (d_near + d_far)
    p = _interp(cl, s, np.array([d_near, d_mid, d_far]))
    t = _unit(p[2] - p[0])
    n = np.array([-t[1], t[0]])
    hw_r, hw_l = _half_widths(road)
    # seen from the junction, the road's a->b right side is on the left of t when at_a is False
    left_ext, right_ext = (hw_l, hw_r) if arm.at_a else (hw_r, hw_l)

    def a_pt(q: FloatArray, ext: float) -> FloatArray:
        return np.asarray(q + n * ext, dtype=np.float64)

    lines = []
    for q in (p[0], p[2]):
        lines.append(np.array([a_pt(q, -right_ext - 0.3), a_pt(q, left_ext + 0.3)]))
    heading = n  # pedestrians cross along +n
    left_of = np.array([-heading[1], heading[0]])
    mids = [0.5 * (ln[0] + ln[1]) for ln in lines]
    li = 0 if float(np.dot(mids[0] - mids[1], left_of)) > 0 else 1
    lw = rm.osm.add_way_xy(lines[li], {"type": "zebra_marking"})
    rw = rm.osm.add_way_xy(lines[1 - li], {"type": "zebra_marking"})
    tags = {
        "type": "lanelet",
        "subtype": "crosswalk",
        "location": "urban",
        "one_way": "no",
        "participant:pedestrian": "yes",
    }
    lid = rm.osm.add_relation([("way", lw, "left"), ("way", rw, "right")], tags)
    center = np.array([a_pt(p[1], -right_ext), a_pt(p[1], left_ext)])
    path = np.array([a_pt(p[1], -right_ext - 2.0), a_pt(p[1], left_ext + 2.0)])
    rm.lanes.append(LaneRec(lid, [], [], lines[li], lines[1 - li], "crosswalk", junction=jid))
    rm.crosswalks.append(CrosswalkRec(lid, jid, center, arm.crosswalk_w_m, path))
    return lid
