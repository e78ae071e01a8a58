"""Junction connectors: straight / left / right lanelets from every approach lane to the exits it may take."""

from __future__ import annotations

import math

import numpy as np
from shapely.geometry import MultiPoint, Polygon

from mapcheck.sim.roadmap import LaneRec, RoadMap, _cross, _lanelet_tags, _unit
from mapcheck.typing import FloatArray


def _heading(xy: FloatArray, at_end: bool) -> FloatArray:
    return _unit(xy[-1] - xy[-2]) if at_end else _unit(xy[1] - xy[0])


def _bezier_curve(p0: FloatArray, h0: FloatArray, p3: FloatArray, h3: FloatArray) -> FloatArray:
    d = float(np.hypot(*(p3 - p0)))
    n = max(2, int(math.ceil(d / 2.0)) + 1)
    if abs(_cross(h0, h3)) < 1e-3 and float(np.dot(h0, h3)) > 0:
        n = 2
    t = np.linspace(0.0, 1.0, n)[:, None]
    p1, p2 = p0 + 0.45 * d * h0, p3 - 0.45 * d * h3
    return np.asarray((1 - t) ** 3 * p0 + 3 * (1 - t) ** 2 * t * p1 + 3 * (1 - t) * t**2 * p2 + t**3 * p3)


def _connector(rm: RoadMap, src: LaneRec, dst: LaneRec, turn: str, jid: int) -> None:
    def bound(
        n0: int, xy0: FloatArray, h0: FloatArray, n3: int, xy3: FloatArray, h3: FloatArray
    ) -> tuple[int, list[int]]:
        pts = _bezier_curve(xy0, h0, xy3, h3)
        ids = [n0] + [rm.osm.add_node(float(x), float(y)) for x, y in pts[1:-1]] + [n3]
        return rm.osm.add_way(ids, {"type": "virtual"}), ids

    h0 = _heading(0.5 * (src.left_xy + src.right_xy), True)
    h3 = _heading(0.5 * (dst.left_xy + dst.right_xy), False)
    lw, ln = bound(src.left_nodes[-1], src.left_xy[-1], h0, dst.left_nodes[0], dst.left_xy[0], h3)
    rw, rn = bound(src.right_nodes[-1], src.right_xy[-1], h0, dst.right_nodes[0], dst.right_xy[0], h3)
    lid = rm.osm.add_relation([("way", lw, "left"), ("way", rw, "right")], _lanelet_tags(None, turn))
    rm.lanes.append(LaneRec(lid, ln, rn, rm.osm.way_xy(lw), rm.osm.way_xy(rw), "connector", junction=jid, turn=turn))


def _turn(h_in: FloatArray, h_out: FloatArray) -> str:
    ang = math.degrees(math.atan2(_cross(h_in, h_out), float(np.dot(h_in, h_out))))
    if abs(ang) < 35:
        return "straight"
    if abs(ang) >= 150:
        return ""
    return "left" if ang > 0 else "right"


def build_junction(rm: RoadMap, jid: int, center_xy: FloatArray) -> None:
    """Connector lanelets from every approach lane to the exits it may take."""
    ins: dict[int, list[LaneRec]] = {}
    outs: dict[int, list[LaneRec]] = {}
    for lt in rm.lanes:
        if lt.ends_at == jid:
            ins.setdefault(lt.road_id, []).append(lt)
        if lt.starts_at == jid and lt.kind == "lane":
            outs.setdefault(lt.road_id, []).append(lt)
    hull_pts = []
    for rid in sorted(ins):
        lanes_in = sorted(ins[rid], key=lambda x: x.index)
        hull_pts += [lanes_in[0].left_xy[-1], lanes_in[-1].right_xy[-1]]
        h_in = _heading(0.5 * (lanes_in[-1].left_xy + lanes_in[-1].right_xy), True)
        regular = [x for x in lanes_in if x.kind == "lane"]
        pocket = [x for x in lanes_in if x.kind == "pocket"]
        for rid_out in sorted(outs):
            if rid_out == rid:
                continue
            lanes_out = sorted(outs[rid_out], key=lambda x: x.index)
            turn = _turn(h_in, _heading(0.5 * (lanes_out[0].left_xy + lanes_out[0].right_xy), False))
            if not turn:
                continue
            pairs: list[tuple[LaneRec, LaneRec]] = []
            if turn == "straight":
                pairs = [(x, lanes_out[min(x.index, len(lanes_out) - 1)]) for x in regular]
            elif turn == "left":
                pairs = [((pocket or regular)[0], lanes_out[0])]
            else:
                pairs = [(regular[-1], lanes_out[-1])]
            for src, dst in pairs:
                _connector(rm, src, dst, turn, jid)
    for rid in sorted(outs):
        lo = sorted(outs[rid], key=lambda x: x.index)
        hull_pts += [lo[0].left_xy[0], lo[-1].right_xy[0]]
    # approach lanes without any connector (e.g. middle lanes at a T-junction's stem) turn like their neighbours
    has_succ = {lt.left_nodes[0] for lt in rm.lanes if lt.kind == "connector" and lt.junction == jid}
    for rid in sorted(ins):
        for x in ins[rid]:
            if x.left_nodes[-1] not in has_succ:
                cands = [
                    o
                    for r2 in sorted(outs)
                    if r2 != rid
                    for o in outs[r2]
                    if _turn(
                        _heading(0.5 * (x.left_xy + x.right_xy), True), _heading(0.5 * (o.left_xy + o.right_xy), False)
                    )
                    in ("left", "right")
                ]
                if cands:
                    dst = min(cands, key=lambda o: abs(o.index - x.index))
                    turn = _turn(
                        _heading(0.5 * (x.left_xy + x.right_xy), True),
                        _heading(0.5 * (dst.left_xy + dst.right_xy), False),
                    )
                    _connector(rm, x, dst, turn, jid)
    if len(hull_pts) >= 3:
        hull = MultiPoint([tuple(p) for p in hull_pts]).convex_hull
        if isinstance(hull, Polygon):
            rm.junction_polys[jid] = np.asarray(hull.exterior.coords, dtype=np.float64)
    del center_xy


def feed_exit_lanes(rm: RoadMap, jid: int) -> None:
    """Give every exit lane without a connector one from the approach lane nearest in index that may turn into it.

    The turn rules of :func:`build_junction` leave an exit lane unfed where, for example, a two-lane one-way street
    is reached only by single left turns; the realistic style calls this after it.
    """
    fed = {lt.right_nodes[-1] for lt in rm.lanes if lt.kind == "connector" and lt.junction == jid}
    ins = [lt for lt in rm.lanes if lt.ends_at == jid]
    for dst in [lt for lt in rm.lanes if lt.starts_at == jid and lt.kind == "lane"]:
        if dst.right_nodes[0] in fed:
            continue
        h_out = _heading(0.5 * (dst.left_xy + dst.right_xy), False)
        cands = [
            (abs(x.index - dst.index), x.id, x, turn)
            for x in ins
            if x.road_id != dst.road_id and (turn := _turn(_heading(0.5 * (x.left_xy + x.right_xy), True), h_out))
        ]
        if cands:
            _, _, src, turn = min(cands, key=lambda c: (c[0], c[1]))
            _connector(rm, src, dst, turn, jid)
            fed.add(dst.right_nodes[0])
