"""Stale maps: the old map a map team would still hold, with the ground truth of every change.

Operates on the OSM XML directly (DTD/entity declarations refused before parsing, so nothing expands) and keeps
the map a valid Lanelet2 map: moved lines get fresh nodes (a stop line's nodes may be shared), deleted lines take
their regulatory element along when it has no other ``ref_line`` (and the element's sign/light way), added lines
come with a new ``traffic_sign`` element that the approach lanelets reference. Node lat/lon come from the map
frame the reader chose; ``local_x``/``local_y`` tags are shifted with the node where present.

Changes are made to painted lines, not map lines: map lines that draw one line of paint (per-lane lines touching
end to end, stacked near-duplicates: ``real_paint.paint_groups``, the grouping worlds around real maps are
painted with) move together (one offset and rotation about the group's centre) or go together. The truth lists
every member; where a group has several, each entry adds ``group`` (member ids), ``painted`` (false for the
stacked twin such a world leaves unpainted) and, when moved, ``paint_offset_m`` (see ``GroupMove``).
"""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from shapely.geometry import LineString

from mapcheck.config import Config
from mapcheck.hdmap import HDMap, load_map
from mapcheck.io import write_bytes_atomic, write_text_atomic
from mapcheck.sim.osm_edit import OsmEditor, parse_osm_tree
from mapcheck.sim.osm_writer import projector_yaml
from mapcheck.sim.real_paint import paint_groups
from mapcheck.sim.stale_added import Approach, added_candidates, oriented_bounds
from mapcheck.typing import FloatArray

TRUTH_FORMAT = "mapcheck-stale-truth"


def _geom(hd: HDMap, xy: FloatArray) -> dict[str, Any]:
    out: dict[str, Any] = {"xy_m": np.round(xy, 4).tolist()}
    out["lonlat"] = np.round(hd.frame.to_wgs84(xy), 10).tolist() if hd.frame.crs is not None else None
    return out


@dataclass(frozen=True)
class LineGroup:
    """Map lines of one painted line (sorted ids) and those a world around the map leaves unpainted."""

    ids: tuple[int, ...]
    unpainted: frozenset[int]


def line_groups(hd: HDMap, ids: list[int]) -> list[LineGroup]:
    """The painted lines among stop lines ``ids``, sorted by first member (generated towns: one line each).

    Grouping and unpainted twins as ``real_paint.paint_groups`` over all the map's stop lines (the order
    ``from_map`` paints in); a group none of whose members is painted counts all of them as painted.
    """
    keep = set(ids)
    groups, twins = paint_groups([(s.id, s.xy_m) for s in hd.stop_line_list()])
    out = []
    for g in groups:
        mem = tuple(sorted(i for i in g if i in keep))
        if mem:
            blank = frozenset(i for i in mem if i in twins)
            out.append(LineGroup(mem, blank if len(blank) < len(mem) else frozenset()))
    return sorted(out, key=lambda g: g.ids)


def _centre(hd: HDMap, ids: tuple[int, ...]) -> FloatArray:
    if len(ids) == 1:
        return hd.stop_lines[ids[0]].midpoint_m
    return np.asarray(np.mean([hd.stop_lines[i].midpoint_m for i in ids], axis=0), dtype=np.float64)


def _heading(hd: HDMap, ids: tuple[int, ...]) -> float:
    """Driving direction at stop lines: their lanelets' exit direction (geometric orientation), else the normal."""
    heads = []
    for sid in ids:
        sl = hd.stop_lines[sid]
        for lid in sl.lanelet_ids or sl.referencing_lanelet_ids:
            if lid in hd.lanelets and hd.lanelets[lid].is_road:
                left, right = oriented_bounds(hd.lanelets[lid])
                c = 0.5 * (left[-1] + right[-1]) - 0.5 * (left[0] + right[0])
                heads.append(math.atan2(float(c[1]), float(c[0])))
    if heads:
        return math.atan2(sum(math.sin(h) for h in heads), sum(math.cos(h) for h in heads))
    d = hd.stop_lines[ids[0]].xy_m[-1] - hd.stop_lines[ids[0]].xy_m[0]
    return math.atan2(float(d[1]), float(d[0])) + math.pi / 2


MIN_CLEAR_M = 0.5  # a moved group's lines stay this far from its paint (a twin must not land on it)
MOVE_TRIES = 20


@dataclass(frozen=True)
class GroupMove:
    """One rigid move of a painted line: offset along ``heading_rad``, rotation about ``centre_m``."""

    offset_m: float
    angle_deg: float
    heading_rad: float
    centre_m: FloatArray
    clearance_m: float | None  # groups: the least distance of a moved member's centre to a painted line

    def apply(self, xy: FloatArray) -> FloatArray:
        """Points moved."""
        a = math.radians(self.angle_deg)
        rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        h, mid = self.heading_rad, self.centre_m
        return np.asarray((xy - mid) @ rot.T + mid + self.offset_m * np.array([math.cos(h), math.sin(h)]))


def _clearance(hd: HDMap, group: LineGroup, mv: GroupMove) -> float:
    painted = [LineString(hd.stop_lines[i].xy_m) for i in group.ids if i not in group.unpainted]
    centres = [LineString(mv.apply(hd.stop_lines[i].xy_m)).interpolate(0.5, normalized=True) for i in group.ids]
    return min(float(c.distance(p)) for c in centres for p in painted)


def _draw_move(hd: HDMap, group: LineGroup, rng: np.random.Generator) -> GroupMove:
    """A move: offset 0.5-5 m either way, in 40 % rotated 2-10 deg.

    A group's draw is repeated until no member's centre lands within ``MIN_CLEAR_M`` of its paint (after
    ``MOVE_TRIES``: a pure 5 m shift).
    """
    h, centre = _heading(hd, group.ids), _centre(hd, group.ids)
    for _ in range(MOVE_TRIES):
        offset = float(rng.uniform(0.5, 5.0)) * float(rng.choice([-1.0, 1.0]))
        angle = float(rng.uniform(2.0, 10.0)) * float(rng.choice([-1.0, 1.0])) if rng.random() < 0.4 else 0.0
        mv = GroupMove(offset, angle, h, centre, None)
        if len(group.ids) == 1:
            return mv
        clear = _clearance(hd, group, mv)
        if clear >= MIN_CLEAR_M:
            return GroupMove(offset, angle, h, centre, clear)
    mv = GroupMove(math.copysign(5.0, offset), 0.0, h, centre, None)
    return replace(mv, clearance_m=_clearance(hd, group, mv))


def _group_fields(group: LineGroup, sid: int) -> dict[str, Any]:
    if len(group.ids) == 1:
        return {}
    return {"group": list(group.ids), "painted": sid not in group.unpainted}


def _move(osm: OsmEditor, hd: HDMap, sid: int, mv: GroupMove, new_node: dict[int, int]) -> dict[str, Any]:
    """Move one line; ``new_node`` (old -> new node id) keeps nodes shared within a group shared."""
    sl = hd.stop_lines[sid]
    new_xy = mv.apply(sl.xy_m)
    old_refs = osm.refs(sid)
    way = osm.ways[sid]
    for nd in way.findall("nd"):
        way.remove(nd)
    new_ids = []
    for p, old in zip(new_xy, old_refs, strict=True):
        if old not in new_node:
            new_node[old] = osm.add_node(p, old)
        new_ids.append(new_node[old])
    for k, n in enumerate(new_ids):
        way.insert(k, ET.Element("nd", {"ref": str(n)}))
    osm.drop_unused_nodes(set(old_refs))
    return {
        "change": "moved",
        "expected_finding": "moved",
        "stop_line_id": sid,
        "intersection_id": sl.intersection_id,
        "lanelet_ids": list(sl.lanelet_ids),
        "offset_m": round(mv.offset_m, 4),
        "angle_deg": round(mv.angle_deg, 4),
        "heading_rad": round(mv.heading_rad, 6),
        "true": _geom(hd, sl.xy_m),
        "stale": _geom(hd, new_xy),
    }


def _move_group(osm: OsmEditor, hd: HDMap, group: LineGroup, rng: np.random.Generator) -> list[dict[str, Any]]:
    mv = _draw_move(hd, group, rng)
    new_node: dict[int, int] = {}
    out = []
    for sid in group.ids:
        ch = {**_move(osm, hd, sid, mv, new_node), **_group_fields(group, sid)}
        if mv.clearance_m is not None:
            ch["paint_offset_m"] = round(mv.clearance_m, 4)
        out.append(ch)
    return out


def _delete(osm: OsmEditor, hd: HDMap, sid: int) -> dict[str, Any]:
    sl = hd.stop_lines[sid]
    refs = osm.refs(sid)
    removed_regs = []
    for rid in osm.relations_referencing("way", sid):
        rel = osm.rels[rid]
        for m in list(rel.findall("member")):
            if m.get("type") == "way" and int(m.get("ref", "0")) == sid:
                rel.remove(m)
        is_reg = any(t.get("k") == "type" and t.get("v") == "regulatory_element" for t in rel.findall("tag"))
        still_ref = any(m.get("role") == "ref_line" for m in rel.findall("member"))
        if is_reg and not still_ref:
            removed_regs.append(rid)
    for rid in removed_regs:
        refers = [
            int(m.get("ref", "0"))
            for m in osm.rels[rid].findall("member")
            if m.get("type") == "way" and m.get("role") == "refers"
        ]
        for user in osm.relations_referencing("relation", rid):
            for m in list(osm.rels[user].findall("member")):
                if m.get("type") == "relation" and int(m.get("ref", "0")) == rid:
                    osm.rels[user].remove(m)
        osm.remove_relation(rid)
        for wid in refers:
            if wid in osm.ways and not osm.relations_referencing("way", wid):
                nodes = set(osm.refs(wid))
                osm.remove_way(wid)
                osm.drop_unused_nodes(nodes)
    osm.remove_way(sid)
    osm.drop_unused_nodes(set(refs))
    return {
        "change": "deleted",
        "expected_finding": "new",
        "stop_line_id": sid,
        "intersection_id": sl.intersection_id,
        "lanelet_ids": list(sl.lanelet_ids),
        "removed_regulatory_element_ids": removed_regs,
        "true": _geom(hd, sl.xy_m),
        "stale": None,
    }


def _add(osm: OsmEditor, hd: HDMap, group: list[Approach]) -> dict[str, Any]:
    h = math.atan2(sum(math.sin(a.heading_rad) for a in group), sum(math.cos(a.heading_rad) for a in group))
    across = np.array([math.sin(h), -math.cos(h)])  # pointing to the right of travel
    pts = np.array([p for a in group for p in (a.left_end_m, a.right_end_m)])
    proj = pts @ across
    xy = np.array([pts[int(np.argmin(proj))], pts[int(np.argmax(proj))]])
    lts = [hd.lanelets[a.lanelet_id] for a in group]
    like = _near_node(osm, lts[0])
    nodes = [osm.add_node(p, like) for p in xy]
    way = osm.add_way(nodes, {"type": "stop_line"})
    side = xy[1] + across * 1.5
    fwd = np.array([math.cos(h), math.sin(h)])
    sign_nodes = [osm.add_node(side - fwd * 0.3, like, 2.0), osm.add_node(side + fwd * 0.3, like, 2.0)]
    sign = osm.add_way(sign_nodes, {"type": "traffic_sign", "subtype": "de206"})
    reg = osm.add_relation(
        [("way", sign, "refers"), ("way", way, "ref_line")], {"type": "regulatory_element", "subtype": "traffic_sign"}
    )
    ids = [a.lanelet_id for a in group]
    for lid in ids:
        ET.SubElement(osm.rels[lid], "member", {"type": "relation", "ref": str(reg), "role": "regulatory_element"})
        # keep tags after members, as OSM writers do
        rel = osm.rels[lid]
        tags = rel.findall("tag")
        for t in tags:
            rel.remove(t)
            rel.append(t)
    return {
        "change": "added",
        "expected_finding": "missing",
        "stop_line_id": way,
        "regulatory_element_id": reg,
        "lanelet_ids": sorted(ids),
        "heading_rad": round(h, 6),
        "true": None,
        "stale": _geom(hd, xy),
    }


def _near_node(osm: OsmEditor, lt: Any) -> int | None:
    if lt.left_id in osm.ways:
        refs = osm.refs(lt.left_id)
        return refs[-1] if refs else None
    return None


PASS_GAP_S = 15.0


def count_passes(trace_xy_m: FloatArray, trace_t_s: FloatArray | None, xy_m: FloatArray, radius_m: float) -> int:
    """How many separate times a trace comes within ``radius_m`` of ``xy_m`` (1 at most without times)."""
    inside = np.flatnonzero(np.linalg.norm(trace_xy_m - np.asarray(xy_m)[None, :2], axis=1) <= radius_m)
    if inside.shape[0] == 0:
        return 0
    if trace_t_s is None:
        return 1
    t = np.sort(np.asarray(trace_t_s, dtype=np.float64)[inside])
    return 1 + int(np.count_nonzero(np.diff(t) > PASS_GAP_S))


def make_stale_map(
    map_path: str | Path,
    out_path: str | Path,
    truth_path: str | Path,
    seed: int,
    moved: int | None = None,
    deleted: int | None = None,
    added: int | None = None,
    config: Config | None = None,
    near_xy_m: FloatArray | None = None,
    near_radius_m: float = 30.0,
    near_t_s: FloatArray | None = None,
    min_passes: int = 1,
) -> dict[str, Any]:
    """Write STALE.osm (+ projector yaml beside it) and TRUTH.json; returns the truth document.

    ``near_xy_m`` (N, 2), e.g. a drive's ego trace, restricts the changes to stop lines and approaches within
    ``near_radius_m`` of those points (so a demo's drives see its changes). With ``near_t_s`` (N,), the trace's
    times, a place also needs ``min_passes`` separate passes (visits more than PASS_GAP_S apart; give each
    drive its own time range so that drives count apart).
    ``moved`` / ``deleted`` count painted lines (``line_groups``: a group of map lines once, placed by its
    centre); the truth lists each member.
    """
    src = Path(map_path)
    hd = load_map(src, config, tolerant=True)
    osm = OsmEditor(parse_osm_tree(src), hd)
    rng = np.random.default_rng([seed, 31])

    def near(xy: FloatArray) -> bool:
        if near_xy_m is None:
            return True
        return count_passes(np.asarray(near_xy_m)[:, :2], near_t_s, xy, near_radius_m) >= min_passes

    all_ids = sorted(sid for sid in hd.stop_lines if sid in osm.ways)
    lines = [g for g in line_groups(hd, all_ids) if near(_centre(hd, g.ids))]
    n = len(lines)
    want = {
        "moved": max(1, round(0.15 * n)) if moved is None else moved,
        "deleted": max(1, round(0.1 * n)) if deleted is None else deleted,
        "added": max(1, round(0.1 * max(n, 5))) if added is None else added,
    }
    order = [lines[i] for i in rng.permutation(n)] if n else []
    n_moved = min(want["moved"], n)
    n_deleted = min(want["deleted"], n - n_moved)
    changes: list[dict[str, Any]] = []
    for g in sorted(order[:n_moved], key=lambda g: g.ids):
        changes += _move_group(osm, hd, g, rng)
    for g in sorted(order[n_moved : n_moved + n_deleted], key=lambda g: g.ids):
        changes += [{**_delete(osm, hd, sid), **_group_fields(g, sid)} for sid in g.ids]
    groups = [g for g in added_candidates(hd) if near(0.5 * (g[0].left_end_m + g[0].right_end_m))]
    pick = [groups[i] for i in sorted(rng.permutation(len(groups))[: want["added"]].tolist())] if groups else []
    for group in pick:
        changes.append(_add(osm, hd, group))
    touched = {c["stop_line_id"] for c in changes if c["change"] != "added"}
    out = Path(out_path)
    write_bytes_atomic(out, osm.to_bytes())
    src_yaml = src.parent / "map_projector_info.yaml"
    yaml_text = src_yaml.read_text(encoding="utf-8") if src_yaml.is_file() else projector_yaml(hd.frame)
    write_text_atomic(out.parent / "map_projector_info.yaml", yaml_text)
    # one count per painted line (a group once), as requested; "unchanged" counts map lines
    keys = {(c["change"], tuple(c.get("group", [c["stop_line_id"]]))) for c in changes}
    counts = {k: sum(1 for kind, _ in keys if kind == k) for k in ("moved", "deleted", "added")}
    truth = {
        "format": TRUTH_FORMAT,
        "version": 1,
        "seed": seed,
        "source_map": str(src),
        "stale_map": str(out),
        "frame": hd.frame.describe(),
        "requested": want,
        "counts": {**counts, "unchanged": len(all_ids) - len(touched)},
        "changes": changes,
        "unchanged_stop_line_ids": [i for i in all_ids if i not in touched],
    }
    write_text_atomic(truth_path, json.dumps(truth, indent=1) + "\n")
    return truth
