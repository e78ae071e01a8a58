"""Lanelet2 OSM -> HDMap: stop lines (painted, referenced or not), implicit stop lines, lanelets, elements."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from mapcheck.hdmap import planar
from mapcheck.hdmap.frames import choose_frame, node_coordinates
from mapcheck.hdmap.intersections import DEFAULT_MERGE_M, group_intersections
from mapcheck.hdmap.model import HDMap, ImplicitStopLine, Lanelet, MapProblem, RegulatoryElement, StopLine
from mapcheck.hdmap.osm import OsmData, parse_osm
from mapcheck.typing import FloatArray

_BOX_PAD_M = 1e-6  # a centerline point, interpolated on the bounds, can lie outside their box by rounding
STOP_END_TOLERANCE_M = 1.5  # a lanelet "ends at" a stop line when its exit-edge midpoint is this close to it
MIN_STOP_LINE_LENGTH_M = 0.05
_SIGNAL_SUBTYPES = {"traffic_light", "traffic_sign"}


def _way_xy(
    osm: OsmData, wid: int, coords: dict[int, tuple[float, float, float]], problems: list[MapProblem]
) -> tuple[FloatArray, FloatArray] | None:
    way = osm.ways[wid]
    missing = [r for r in way.refs if r not in coords]
    if missing:
        known = [r for r in missing if r in osm.nodes]
        why = "invalid coordinates" if known else "missing nodes"
        problems.append(
            MapProblem(
                "way.missing_nodes", "error", "way", wid, f"{why}: {', '.join(map(str, missing[:5]))}; way dropped"
            )
        )
        return None
    pts = np.array([coords[r] for r in way.refs], dtype=np.float64).reshape(-1, 3)
    return pts[:, :2], pts[:, 2]


def _bound_boxes(lanelets: dict[int, Lanelet], ids: list[int]) -> FloatArray:
    """(L, 4) box of each lanelet's two bounds: it holds the centerline (to rounding, see _BOX_PAD_M)."""
    if not ids:
        return np.zeros((0, 4))
    pts = np.concatenate([xy for i in ids for xy in (lanelets[i].left_m, lanelets[i].right_m)])
    starts = np.cumsum([0] + [len(lanelets[i].left_m) + len(lanelets[i].right_m) for i in ids[:-1]])
    return np.hstack([np.minimum.reduceat(pts, starts), np.maximum.reduceat(pts, starts)])


def _norm(v: FloatArray) -> float:
    """``np.linalg.norm`` of a vector, bit for bit (it is ``sqrt(v.dot(v))``), without its per-call overhead."""
    return math.sqrt(float(v.dot(v)))


def _build_lanelets(osm: OsmData, xy_of: dict[int, FloatArray], problems: list[MapProblem]) -> dict[int, Lanelet]:
    lanelets: dict[int, Lanelet] = {}
    for rel in osm.relations.values():
        if rel.tags.get("type") != "lanelet":
            continue
        left = [ref for t, role, ref in rel.members if role == "left" and t == "way"]
        right = [ref for t, role, ref in rel.members if role == "right" and t == "way"]
        regs = tuple(ref for t, role, ref in rel.members if role == "regulatory_element" and t == "relation")
        if len(left) != 1 or len(right) != 1:
            problems.append(
                MapProblem("lanelet.bounds", "error", "relation", rel.id, "lanelet needs one left and one right way")
            )
            continue
        if left[0] not in xy_of or right[0] not in xy_of:
            problems.append(
                MapProblem(
                    "relation.missing_members", "error", "relation", rel.id, "lanelet bound way is missing; dropped"
                )
            )
            continue
        lxy, rxy = xy_of[left[0]], xy_of[right[0]]
        # Lanelet2 may use inverted bounds (a centre line shared by opposite lanes): orient both bounds alike,
        # then along the driving direction, which is the one that has the left bound on the left.
        if _norm(lxy[0] - rxy[0]) + _norm(lxy[-1] - rxy[-1]) > _norm(lxy[0] - rxy[-1]) + _norm(lxy[-1] - rxy[0]):
            rxy = rxy[::-1]
        d = 0.5 * (lxy[-1] + rxy[-1]) - 0.5 * (lxy[0] + rxy[0])
        side = lxy.mean(axis=0) - rxy.mean(axis=0)
        if d[0] * side[1] - d[1] * side[0] < 0:
            lxy, rxy = lxy[::-1], rxy[::-1]
        for r in regs:
            if r not in osm.relations:
                problems.append(
                    MapProblem(
                        "relation.missing_members", "warning", "relation", rel.id, f"regulatory element {r} missing"
                    )
                )
        lanelets[rel.id] = Lanelet(
            rel.id, lxy, rxy, left[0], right[0], dict(rel.tags), tuple(r for r in regs if r in osm.relations)
        )
    return _link_topology(lanelets)


def _link_topology(lanelets: dict[int, Lanelet]) -> dict[int, Lanelet]:
    """Successors: lanelet B follows A when B's entry edge coincides with A's exit edge (within 0.1 m)."""
    ids = sorted(lanelets)
    if not ids:
        return lanelets
    ends = np.array([lanelets[i].end_m.reshape(-1) for i in ids])
    starts = np.array([lanelets[i].start_m.reshape(-1) for i in ids])
    succ: dict[int, list[int]] = {i: [] for i in ids}
    pred: dict[int, list[int]] = {i: [] for i in ids}
    end_mid = 0.5 * (ends[:, :2] + ends[:, 2:])
    start_mid = 0.5 * (starts[:, :2] + starts[:, 2:])
    for a_idx, b_idx in zip(*planar.near_pairs(end_mid, start_mid, 0.1), strict=True):
        a, b = ids[int(a_idx)], ids[int(b_idx)]
        if b != a and np.abs(ends[a_idx] - starts[b_idx]).max() < 0.1:
            succ[a].append(b)
            pred[b].append(a)
    return {
        i: Lanelet(
            lt.id,
            lt.left_m,
            lt.right_m,
            lt.left_id,
            lt.right_id,
            lt.tags,
            lt.regulatory_element_ids,
            tuple(sorted(succ[i])),
            tuple(sorted(pred[i])),
        )
        for i, lt in lanelets.items()
    }


class _Edges:
    """The lanelets' exit or entry edge midpoints (one per lanelet, in ``ids`` order) and their index."""

    def __init__(self, mids: FloatArray) -> None:
        self.mids = mids.reshape(-1, 2)
        self.index = planar.BoxIndex(np.hstack([self.mids, self.mids]))


def _edge_lanelets(line_xy: FloatArray, lanelets: dict[int, Lanelet], edges: _Edges, ids: list[int]) -> list[int]:
    """Road lanelets whose edge midpoint (``edges``) is near the line and whose heading crosses it."""
    cand = edges.index.query(planar.bounds(line_xy), pad=STOP_END_TOLERANCE_M)
    if not len(cand):
        return []
    d = line_xy[-1] - line_xy[0]
    line_dir = math.atan2(float(d[1]), float(d[0]))
    length = max(planar.line_length(line_xy), 1e-9)
    out = []
    for idx in cand[planar.point_line_distances(edges.mids[cand], line_xy) <= STOP_END_TOLERANCE_M]:
        # The edge's midpoint, not a corner node it shares with an adjacent lane, must lie along the line.
        lt = lanelets[ids[int(idx)]]
        along = planar.project(line_xy, edges.mids[int(idx)]) / length
        if not 0.05 < along < 0.95:
            continue
        if lt.is_road and abs(math.sin(lt.heading_end_rad - line_dir)) > math.sin(math.radians(45)):
            out.append(lt.id)
    return sorted(out)


def _stopped_lanelets(
    line_xy: FloatArray,
    ref_lanelets: list[int],
    lanelets: dict[int, Lanelet],
    trees: tuple[_Edges, _Edges, planar.BoxIndex],
    ids: list[int],
) -> list[int]:
    """The lanelets whose driving the line stops.

    Lanelets whose exit edge lies on the line; else the predecessors of lanelets that start on it (Autoware
    attaches traffic lights to the lanelets inside the junction); else road lanelets whose centerline crosses it;
    else the lanelets that reference it.
    """
    ending = _edge_lanelets(line_xy, lanelets, trees[0], ids)
    if ending:
        return ending
    starting = _edge_lanelets(line_xy, lanelets, trees[1], ids)
    preds = sorted({p for lt in starting for p in lanelets[lt].predecessors})
    if preds or starting:
        return preds or starting
    crossing = []
    d = line_xy[-1] - line_xy[0]
    line_dir = math.atan2(float(d[1]), float(d[0]))
    for idx in trees[2].query(planar.bounds(line_xy), pad=_BOX_PAD_M):
        lt = lanelets[ids[int(idx)]]
        c = lt.centerline_m
        hit = planar.intersection_centroid(c, line_xy)  # None: they do not meet
        if hit is None or not lt.is_road:
            continue
        k = int(np.argmin(np.linalg.norm(c - hit, axis=1)))
        k = min(max(k, 1), len(c) - 1)
        h = math.atan2(float(c[k, 1] - c[k - 1, 1]), float(c[k, 0] - c[k - 1, 0]))
        if abs(math.sin(h - line_dir)) > math.sin(math.radians(45)):
            crossing.append(lt.id)
    return sorted(crossing) or sorted(ref_lanelets)


# long: one pass over the parsed OSM document that builds the map's objects in dependency order
def load_lanelet2(
    path: str | Path,
    origin: str = "",
    local_crs: str | None = None,
    implicit_from_lanelet_end: bool = True,
    merge_m: float = DEFAULT_MERGE_M,
) -> HDMap:
    """Read a Lanelet2 OSM map; problems are collected on the map (the caller decides strictness)."""
    p = Path(path)
    osm = parse_osm(p)
    problems = list(osm.problems)
    frame, use_local, rule = choose_frame(osm, p, origin, local_crs, problems)
    coords = node_coordinates(osm, frame, use_local, problems)
    xy_of: dict[int, FloatArray] = {}
    z_of: dict[int, FloatArray] = {}
    for wid in osm.ways:
        got = _way_xy(osm, wid, coords, problems)
        if got is not None:
            xy_of[wid], z_of[wid] = got
    lanelets = _build_lanelets(osm, xy_of, problems)
    regs: dict[int, RegulatoryElement] = {}
    for rel in osm.relations.values():
        if rel.tags.get("type") == "regulatory_element":
            for t, _role, ref in rel.members:
                present: set[int] | Any = {"way": osm.ways, "node": osm.nodes, "relation": osm.relations}.get(t, set())
                if ref not in present:
                    problems.append(
                        MapProblem("relation.missing_members", "error", "relation", rel.id, f"member {t} {ref} missing")
                    )
            regs[rel.id] = RegulatoryElement(rel.id, rel.tags.get("subtype", ""), dict(rel.tags), tuple(rel.members))
    # Which elements and lanelets reference each way.
    reg_refs: dict[int, list[int]] = {}
    for reg in regs.values():
        for t, _role, ref in reg.members:
            if t == "way":
                reg_refs.setdefault(ref, []).append(reg.id)
    lanelets_of_reg: dict[int, list[int]] = {}
    for lt in lanelets.values():
        for r in lt.regulatory_element_ids:
            lanelets_of_reg.setdefault(r, []).append(lt.id)
    lt_ids = sorted(lanelets)
    trees = (  # edge midpoints: (left + right) / 2, the edge's mean(axis=0) bit for bit
        _Edges((np.array([lanelets[i].left_m[-1] for i in lt_ids]) + [lanelets[i].right_m[-1] for i in lt_ids]) / 2),
        _Edges((np.array([lanelets[i].left_m[0] for i in lt_ids]) + [lanelets[i].right_m[0] for i in lt_ids]) / 2),
        planar.BoxIndex(_bound_boxes(lanelets, lt_ids)),
    )
    stop_lines: dict[int, StopLine] = {}
    for way in osm.ways.values():
        if way.tags.get("type") != "stop_line":
            continue
        if way.id not in xy_of:
            continue
        xy = xy_of[way.id]
        if len(way.refs) < 2:
            problems.append(
                MapProblem("stop_line.single_node", "error", "way", way.id, "stop line has fewer than 2 nodes")
            )
            continue
        length = float(np.sum(np.linalg.norm(np.diff(xy, axis=0), axis=1)))
        if length < MIN_STOP_LINE_LENGTH_M:
            problems.append(
                MapProblem("stop_line.zero_length", "error", "way", way.id, f"stop line is {length:.3f} m long")
            )
            continue
        reg_ids = tuple(sorted(set(reg_refs.get(way.id, []))))
        ref_lts = sorted({lt for r in reg_ids for lt in lanelets_of_reg.get(r, [])})
        stopped = _stopped_lanelets(xy, ref_lts, lanelets, trees, lt_ids)
        heads = [lanelets[i].heading_end_rad for i in stopped if lanelets[i].is_road]
        heading = math.atan2(sum(math.sin(h) for h in heads), sum(math.cos(h) for h in heads)) if heads else math.nan
        stop_lines[way.id] = StopLine(
            way.id, xy, dict(way.tags), z_of[way.id], reg_ids, tuple(ref_lts), tuple(stopped), heading
        )
    implicit: list[ImplicitStopLine] = []
    if implicit_from_lanelet_end:
        for lt in lanelets.values():
            for r in lt.regulatory_element_ids:
                elem = regs.get(r)
                if elem is not None and elem.subtype in _SIGNAL_SUBTYPES and not elem.refs("ref_line"):
                    implicit.append(ImplicitStopLine(lt.id, r, lt.end_m))
    extra = {
        w.id: (dict(w.tags), xy_of[w.id])
        for w in osm.ways.values()
        if w.id in xy_of and w.tags.get("type") not in (None, "stop_line")
    }
    intersections, stop_lines = group_intersections(stop_lines, lanelets, merge_m)
    return HDMap(
        source=str(p),
        frame=frame,
        stop_lines=stop_lines,
        lanelets=lanelets,
        regulatory_elements=regs,
        intersections=intersections,
        implicit_stop_lines=tuple(sorted(implicit, key=lambda s: (s.lanelet_id, s.regulatory_element_id))),
        problems=tuple(problems),
        format="lanelet2",
        frame_rule=rule,
        extra_ways=extra,
    )
