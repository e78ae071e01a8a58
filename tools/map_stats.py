"""Stop-line geometry of Lanelet2 maps: per-map tables and pooled quantiles.

    .venv/bin/python tools/map_stats.py MAP... [--json OUT]

Per stop line (map frame, metres; lanes are the reader's ``StopLine.lanelet_ids``):

- ``length_m``: polyline length;
- ``setback_m``: along the lane, from where the line crosses the lanelet centreline to the lanelet's end
  (mean over the line's lanelets; 0 = the line is the lanelet's exit edge);
- ``to_fork_m``: the same, but to the end of the lane's chain of single-successor lanelets (the junction entry);
- ``angle_deg``: between line and lane direction at the crossing (90 = perpendicular), ``off_perp_deg`` = 90 - it;
- ``lanes``: road lanelets the line stops; ``lines_per_approach``: stop lines touching end to end (endpoints
  within 0.5 m, headings within 30 degrees) in the line's group;
- ``one_way``: no opposite-direction road lanelet (heading within 45 degrees of reversed) within 4 m of the line;
- ``crosswalk_m``: distance to the nearest crosswalk lanelet / pedestrian_marking / zebra_marking beyond the
  line (inside the corridor swept 10 m ahead of it; None if none);
- ``lane_line_m``: distance to the nearest line_thin/line_thick paint within 4 m that is not behind the line
  (the approach's own lane lines that end within 5 cm past the line do not count; None if none);
  ``painted``: the map has line_thin/line_thick ways at all (CARLA conversions have none).

Lines that stop no road lanelet are not measured (counted as ``unattached``). A map whose stop lines mostly lie
more than 1 km from every lanelet (a wrong frame) is skipped and reported.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from shapely.geometry import LineString, Point, Polygon
from shapely.ops import nearest_points

from mapcheck.hdmap import load_map
from mapcheck.hdmap.model import HDMap, Lanelet, StopLine

FAR_M = 1000.0  # a stop line this far from every lanelet is in another frame than the lanes
NEAR_M = 4.0
CROSSWALK_AHEAD_M = 10.0
QUANTILES = (5, 25, 50, 75, 95)
NUMERIC = ("length_m", "setback_m", "to_fork_m", "off_perp_deg", "lanes", "lines_per_approach", "crosswalk_m",
           "lane_line_m")
SHARES = {
    "multi_lane": lambda r: r["lanes"] >= 2,
    "multi_line_approach": lambda r: r["lines_per_approach"] >= 2,
    "setback_gt_1m": lambda r: r["setback_m"] is not None and r["setback_m"] > 1.0,
    "skew_ge_9deg": lambda r: r["off_perp_deg"] is not None and r["off_perp_deg"] >= 9.0,
    "one_way": lambda r: bool(r["one_way"]),
    "crosswalk_le_5m": lambda r: r["crosswalk_m"] is not None and r["crosswalk_m"] <= 5.0,
    "crosswalk_le_10m": lambda r: r["crosswalk_m"] is not None,
    "lane_line_le_4m": lambda r: r["lane_line_m"] is not None,
}
PAINTED_SHARE = "lane_line_le_4m_painted"  # lane_line_le_4m over the maps that have lane-line ways


def _unit(v: np.ndarray) -> np.ndarray:
    return np.asarray(v / max(float(np.hypot(v[0], v[1])), 1e-12))


def _crossing(line: LineString, lt: Lanelet) -> tuple[float, np.ndarray]:
    """(arc length along the centreline where the line crosses it (or comes closest), lane direction there)."""
    c = lt.centerline_m
    cl = LineString(c)
    hit = line.intersection(cl)
    p = hit.centroid if not hit.is_empty else nearest_points(line, cl)[1]
    s = float(cl.project(p))
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(c, axis=0), axis=1))])
    k = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(c) - 2))
    return s, _unit(c[k + 1] - c[k])


def _to_fork(hd: HDMap, lid: int, rest_m: float, limit_m: float = 60.0) -> float:
    """Distance from a point ``rest_m`` before the end of ``lid`` to the end of its single-successor chain."""
    d, cur, seen = rest_m, lid, {lid}
    while d < limit_m:
        succ = hd.lanelets[cur].successors
        if len(succ) != 1 or succ[0] in seen or len(hd.lanelets[succ[0]].predecessors) != 1:
            break
        cur = succ[0]
        seen.add(cur)
        d += hd.lanelets[cur].length_m
    return d


def _corridor(p0: np.ndarray, p1: np.ndarray, h: np.ndarray, ahead_m: float, widen_m: float) -> Polygon:
    """The quadrilateral the chord p0-p1 sweeps ``ahead_m`` along h (negative: behind), widened sideways."""
    a = _unit(p1 - p0)
    q0, q1 = p0 - a * widen_m, p1 + a * widen_m
    return Polygon([q0, q1, q1 + h * ahead_m, q0 + h * ahead_m])


def _groups(lines: list[StopLine], heads: dict[int, np.ndarray]) -> dict[int, int]:
    """Size of each line's group of lines touching end to end with similar heading."""
    parent = {sl.id: sl.id for sl in lines}

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    ends = [(sl.id, sl.xy_m[k]) for sl in lines for k in (0, -1)]
    tree = shapely.STRtree(shapely.points([e for _, e in ends])) if ends else None
    for i, e in ends:
        if tree is None:
            break
        for j_idx in tree.query(Point(e), predicate="dwithin", distance=0.5):
            j = ends[int(j_idx)][0]
            if j != i and float(np.dot(heads[i], heads[j])) > math.cos(math.radians(30)):
                parent[find(i)] = find(j)
    size: dict[int, int] = {}
    for sl in lines:
        size[find(sl.id)] = size.get(find(sl.id), 0) + 1
    return {sl.id: size[find(sl.id)] for sl in lines}


class _Index:
    """Spatial indexes of one map: road centrelines, crosswalk geometry, lane-line paint."""

    def __init__(self, hd: HDMap) -> None:
        self.road = [lt for lt in hd.lanelets.values() if lt.is_road and len(lt.centerline_m) >= 2]
        self.road_tree = shapely.STRtree([LineString(lt.centerline_m) for lt in self.road]) if self.road else None
        cross: list[Any] = [
            Polygon(np.concatenate([lt.left_m, lt.right_m[::-1]])).buffer(0)
            for lt in hd.lanelets.values()
            if lt.tags.get("subtype") == "crosswalk" and len(lt.left_m) + len(lt.right_m) >= 3
        ]
        cross += [LineString(xy) for t, xy in hd.extra_ways.values()
                  if t.get("type") in ("pedestrian_marking", "zebra_marking") and len(xy) >= 2]
        self.cross, self.cross_tree = cross, (shapely.STRtree(cross) if cross else None)
        paint = [LineString(xy) for t, xy in hd.extra_ways.values()
                 if t.get("type") in ("line_thin", "line_thick") and len(xy) >= 2]
        self.paint, self.paint_tree = paint, (shapely.STRtree(paint) if paint else None)

    def near(self, tree: shapely.STRtree | None, geoms: list[Any], g: Any, d: float) -> list[Any]:
        if tree is None:
            return []
        return [geoms[int(i)] for i in tree.query(g, predicate="dwithin", distance=d)]


def _one_way(idx: _Index, line: LineString, head: np.ndarray, own: set[int]) -> bool:
    for i in idx.road_tree.query(line, predicate="dwithin", distance=NEAR_M) if idx.road_tree else []:
        lt = idx.road[int(i)]
        if lt.id in own:
            continue
        _, h = _crossing(line, lt)
        if float(np.dot(h, head)) < -math.cos(math.radians(45)):
            return False
    return True


# long: one row of measurements per stop line, each a few lines of geometry on the same local frame
def map_label(path: str | Path) -> str:
    """A map's name: the file stem, or the folder name for a simulated world's DIR/map.osm."""
    p = Path(path)
    return p.parent.name if p.stem == "map" else p.stem


def line_rows(hd: HDMap) -> list[dict[str, Any]]:
    """One row of measurements per stop line that stops at least one road lanelet."""
    idx = _Index(hd)
    lines = [sl for sl in hd.stop_line_list() if any(hd.lanelets[i].is_road for i in sl.lanelet_ids)]
    rows: list[dict[str, Any]] = []
    heads: dict[int, np.ndarray] = {}
    for sl in lines:
        line = LineString(sl.xy_m)
        own = [hd.lanelets[i] for i in sl.lanelet_ids if hd.lanelets[i].is_road]
        setbacks, forks, angles, hs = [], [], [], []
        chord = _unit(sl.xy_m[-1] - sl.xy_m[0])
        for lt in own:
            s, h = _crossing(line, lt)
            rest = max(lt.length_m - s, 0.0)
            setbacks.append(rest)
            forks.append(_to_fork(hd, lt.id, rest))
            angles.append(math.degrees(math.acos(min(abs(float(np.dot(chord, h))), 1.0))))
            hs.append(h)
        head = _unit(np.sum(hs, axis=0))
        heads[sl.id] = head
        p0, p1 = sl.xy_m[0], sl.xy_m[-1]
        ahead = _corridor(p0, p1, head, CROSSWALK_AHEAD_M, 0.0)
        cw = [line.distance(g.intersection(ahead)) for g in idx.near(idx.cross_tree, idx.cross, ahead, 0.0)]
        cw = [d for d in cw if math.isfinite(d)]
        behind = _corridor(p0 + 0.05 * head, p1 + 0.05 * head, head, -60.0, 0.4)  # 5 cm tolerance ahead
        zone = line.buffer(NEAR_M)
        paint = [
            line.distance(rest)
            for g in idx.near(idx.paint_tree, idx.paint, line, NEAR_M)
            if not (rest := g.intersection(zone).difference(behind)).is_empty
        ]
        angle = float(np.mean(angles))
        rows.append({
            "map": map_label(hd.source),
            "id": sl.id,
            "length_m": round(sl.length_m, 3),
            "setback_m": round(float(np.mean(setbacks)), 3),
            "to_fork_m": round(float(np.mean(forks)), 3),
            "angle_deg": round(angle, 2),
            "off_perp_deg": round(90.0 - angle, 2),
            "lanes": len(own),
            "one_way": _one_way(idx, line, head, {lt.id for lt in own}),
            "crosswalk_m": round(min(cw), 3) if cw else None,
            "lane_line_m": round(min(paint), 3) if paint else None,
            "painted": bool(idx.paint),
        })
    groups = _groups(lines, heads)
    for r in rows:
        r["lines_per_approach"] = groups[r["id"]]
    return rows


def far_share(hd: HDMap) -> float:
    """Share of stop lines farther than FAR_M from every lanelet (a map read in a wrong frame)."""
    polys = [LineString(lt.centerline_m) for lt in hd.lanelets.values() if len(lt.centerline_m) >= 2]
    if not hd.stop_lines or not polys:
        return 0.0
    tree = shapely.STRtree(polys)
    far = sum(not len(tree.query(sl.geometry, predicate="dwithin", distance=FAR_M)) for sl in hd.stop_lines.values())
    return far / len(hd.stop_lines)


def summarize(rows: list[dict[str, Any]], unattached: int | None = None) -> dict[str, Any]:
    """Quantiles of the numeric measures (over the lines that have them) and shares of the flags."""
    out: dict[str, Any] = {"lines": len(rows), "quantiles": {}, "shares": {}}
    if unattached is not None:
        out["unattached"] = unattached
    for k in NUMERIC:
        v = np.array([r[k] for r in rows if r[k] is not None], dtype=np.float64)
        out["quantiles"][k] = (
            {"n": int(len(v)), **{f"p{q}": round(float(np.percentile(v, q)), 2) for q in QUANTILES}} if len(v) else
            {"n": 0}
        )
    for name, f in SHARES.items():
        out["shares"][name] = round(sum(bool(f(r)) for r in rows) / len(rows), 3) if rows else None
    painted = [r for r in rows if r["painted"]]
    out["shares"][PAINTED_SHARE] = (
        round(sum(r["lane_line_m"] is not None for r in painted) / len(painted), 3) if painted else None
    )
    return out


def format_summary(title: str, s: dict[str, Any]) -> str:
    """A plain-text table of a summary."""
    extra = f" ({s['unattached']} more stop no road lanelet)" if s.get("unattached") else ""
    lines = [f"{title}: {s['lines']} stop lines{extra}", f"  {'measure':<20}{'n':>5}" + "".join(f"{f'p{q}':>8}" for q in
                                                                                       QUANTILES)]
    for k, q in s["quantiles"].items():
        vals = "".join(f"{q[f'p{p}']:>8.2f}" for p in QUANTILES) if q["n"] else "       -" * len(QUANTILES)
        lines.append(f"  {k:<20}{q['n']:>5}{vals}")
    lines.append("  shares: " + ", ".join(f"{k} {v:.2f}" for k, v in s["shares"].items() if v is not None))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("maps", nargs="+", type=Path)
    ap.add_argument("--json", type=Path, default=None, help="write per-map and pooled summaries and rows here")
    args = ap.parse_args(argv)
    pooled: list[dict[str, Any]] = []
    doc: dict[str, Any] = {"maps": {}, "skipped": {}}
    for p in args.maps:
        hd = load_map(p, tolerant=True)
        far = far_share(hd)
        if far > 0.5:
            why = f"{far:.0%} of its stop lines lie > {FAR_M:.0f} m from every lanelet (wrong frame)"
            print(f"{map_label(p)}: skipped: {why}\n")
            doc["skipped"][map_label(p)] = why
            continue
        rows = line_rows(hd)
        pooled += rows
        s = summarize(rows, len(hd.stop_lines) - len(rows))
        doc["maps"][map_label(p)] = s
        print(format_summary(map_label(p), s) + "\n")
    doc["command"] = "tools/map_stats.py " + " ".join(str(p) for p in args.maps)
    doc["pooled"] = summarize(pooled)
    doc["rows"] = pooled
    print(format_summary(f"pooled over {len(doc['maps'])} maps", doc["pooled"]))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        head = json.dumps({k: v for k, v in doc.items() if k != "rows"}, indent=1)
        rows = ",\n  ".join(json.dumps(r) for r in pooled)  # one line per stop line
        args.json.write_text(f'{head[:-2]},\n "rows": [\n  {rows}\n ]\n}}\n', encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
