"""Worlds around a real Lanelet2 map: road surface from lanelet bounds, paint from linestring types.

Buildings, trees, poles and parked cars are placed off the road. The map is copied as DIR/map.osm with a
projector file that pins the frame the reader chose.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import LineString, Polygon
from shapely.geometry.base import BaseGeometry
from shapely.ops import unary_union

from mapcheck.config import Config
from mapcheck.hdmap import HDMap, load_map, map_file_of
from mapcheck.io import write_bytes_atomic, write_text_atomic
from mapcheck.sim.osm_writer import projector_yaml, stop_lines_geojson
from mapcheck.sim.real_paint import (
    PAINT_RULES,
    country_of,
    crossing_edges,
    paint_groups,
    ring_stripe,
    street_visibilities,
    unpainted_ways,
)
from mapcheck.sim.scenery import (
    SIDEWALK_Z_M,
    place_buildings,
    place_parked_cars,
    place_poles,
    place_trees,
    polygons_of,
)
from mapcheck.sim.stale_added import oriented_bounds
from mapcheck.sim.synth import DASH_M, LANE_MARK_W_M
from mapcheck.sim.world import CrosswalkPath, PaintMark, StopLineTruth, Surface, TrafficDemand, World, world_json_text
from mapcheck.typing import FloatArray

_NOT_ROAD = {"walkway", "stairs", "crosswalk", "rail"}
MARGIN_M = 30.0


def _lanelet_poly(hd: HDMap, lid: int) -> Polygon:
    left, right = oriented_bounds(hd.lanelets[lid])
    p = Polygon(np.concatenate([left, right[::-1]]))
    return p if p.is_valid else p.buffer(0)


def _rings(geom: BaseGeometry) -> list[list[FloatArray]]:
    return [
        [np.asarray(r.coords, dtype=np.float64)[:, :2] for r in [p.exterior, *p.interiors]] for p in polygons_of(geom)
    ]


def _paint_from_ways(
    hd: HDMap, crosswalk_bounds: set[int], lone: list[int], rng: np.random.Generator
) -> list[PaintMark]:
    out = []
    blank = unpainted_ways(hd)
    lone_edges = set(lone)
    for wid in sorted(hd.extra_ways):
        tags, xy = hd.extra_ways[wid]
        kind, sub = tags.get("type", ""), tags.get("subtype", "")
        if len(xy) < 2 or wid in blank:
            continue
        vis = float(rng.uniform(0.15, 0.45)) if rng.random() < 0.1 else float(rng.uniform(0.55, 1.0))
        if kind in ("line_thin", "line_thick"):
            width = LANE_MARK_W_M if kind == "line_thin" else 0.25
            if sub in ("solid_solid", "solid_dashed", "dashed_solid"):
                out.append(PaintMark("solid", xy, 2.5 * width, vis, None, wid))
            elif sub == "dashed":
                out.append(PaintMark("dashed", xy, width, vis, DASH_M, wid))
            else:
                out.append(PaintMark("solid", xy, width, vis, None, wid))
        elif kind == "pedestrian_marking" and wid not in crosswalk_bounds and wid in lone_edges:
            stripe = ring_stripe(xy)
            if stripe is not None:  # a stripe of a crossing drawn as an area (Autoware style)
                out.append(PaintMark("solid", stripe[0], min(max(stripe[1], 0.3), 1.0), vis, None, wid))
            elif float(np.sum(np.hypot(*np.diff(xy, axis=0).T))) <= 3.0:  # a stripe drawn as a line
                out.append(PaintMark("solid", xy, 0.45, vis, None, wid))
            else:  # an edge without its partner: a dashed crossing border
                out.append(PaintMark("dashed", xy, 0.2, vis, (0.5, 0.5), wid))
        elif kind == "bike_marking":
            out.append(PaintMark("dashed", xy, LANE_MARK_W_M, vis, (1.0, 1.0), wid))
    return out


# long: the world's layers (roads, paint, kerbs, scenery) are built in one sequence over the map
def build_world_from_map(hd: HDMap, seed: int) -> World:
    """A world whose roads, paint and stop lines are those of ``hd`` and whose scenery is random (seeded)."""
    rng = np.random.default_rng([seed, 101])
    road_ids = sorted(i for i, lt in hd.lanelets.items() if lt.tags.get("subtype", "road") not in _NOT_ROAD)
    walk_ids = sorted(i for i, lt in hd.lanelets.items() if lt.tags.get("subtype") in ("walkway", "stairs"))
    cross_ids = sorted(i for i, lt in hd.lanelets.items() if lt.tags.get("subtype") == "crosswalk")
    road = unary_union([_lanelet_poly(hd, i) for i in road_ids]) if road_ids else Polygon()
    road = road.buffer(1.0, quad_segs=2).buffer(-1.0, quad_segs=2)  # close slivers between lanelets
    x0, y0, x1, y1 = hd.bounds_m
    bounds = (x0 - MARGIN_M, y0 - MARGIN_M, x1 + MARGIN_M, y1 + MARGIN_M)
    sidewalk_m = float(rng.uniform(2.0, 3.0))
    rule = PAINT_RULES[country_of(hd.frame.origin_lat, hd.frame.origin_lon)]
    surfaces = []
    if not road.is_empty:
        surfaces.append(Surface("concrete", SIDEWALK_Z_M, _rings(road.buffer(sidewalk_m, quad_segs=4))))
    if walk_ids:
        surfaces.append(
            Surface("concrete", SIDEWALK_Z_M, _rings(unary_union([_lanelet_poly(hd, i) for i in walk_ids])))
        )
    if not road.is_empty:
        surfaces.append(Surface("asphalt", 0.0, _rings(road)))
    crosswalk_bounds: set[int] = set()
    for i in cross_ids:
        crosswalk_bounds |= {hd.lanelets[i].left_id, hd.lanelets[i].right_id}
    edges = [
        (w, xy)
        for w, (tags, xy) in sorted(hd.extra_ways.items())
        if tags.get("type") == "pedestrian_marking" and w not in crosswalk_bounds and len(xy) >= 2
    ]
    crossings, lone = crossing_edges(edges)  # a crossing drawn as its two edges is one zebra between them
    paint = _paint_from_ways(hd, crosswalk_bounds, lone, rng)
    for cr in crossings:
        paint.append(
            PaintMark("zebra", cr.xy_m, cr.width_m, float(rng.uniform(0.5, 1.0)), rule.zebra_m, cr.edge_ids[0])
        )
    stripe_mids = np.array([xy.mean(axis=0) for _, xy in edges]).reshape(-1, 2)
    paths = []
    for i in cross_ids:
        lt = hd.lanelets[i]
        left, right = oriented_bounds(lt)
        c = lt.centerline_m
        width = max(float(LineString(left).hausdorff_distance(LineString(right))), 1.5)
        # a crossing drawn stripe by stripe (Autoware) is painted from its ways; any other gets a zebra
        area = _lanelet_poly(hd, i).buffer(0.5)
        if not shapely.contains_xy(area, stripe_mids[:, 0], stripe_mids[:, 1]).any():
            paint.append(PaintMark("zebra", c, width, float(rng.uniform(0.5, 1.0)), rule.zebra_m, i))
        d = (c[-1] - c[0]) / max(float(np.linalg.norm(c[-1] - c[0])), 1e-9)
        paths.append(CrosswalkPath(i, np.array([c[0] - 2.0 * d, c[-1] + 2.0 * d]), 0))
    sls = hd.stop_line_list()
    groups, twins = paint_groups([(s.id, s.xy_m) for s in sls])
    group_vis = street_visibilities(len(groups), rng)
    group_w = rng.uniform(*rule.stop_width_m, size=len(groups))
    look = {sid: (float(v), float(w)) for g, v, w in zip(groups, group_vis, group_w, strict=True) for sid in g}
    inter_of = {
        sid: k + 1 for k, key in enumerate(sorted(hd.intersections)) for sid in hd.intersections[key].stop_line_ids
    }
    truth = []
    for s in sls:
        v, width = look[s.id]
        if s.id not in twins:  # of a stacked pair, the street has one paint
            paint.append(PaintMark("stop_line", s.xy_m, width, v, None, s.id))
        subtypes = {hd.regulatory_elements[r].subtype for r in s.regulatory_element_ids if r in hd.regulatory_elements}
        control = "traffic_light" if "traffic_light" in subtypes else ("traffic_sign" if subtypes else "unknown")
        truth.append(StopLineTruth(s.id, s.xy_m, float(v), width, inter_of.get(s.id, 0), tuple(s.lanelet_ids), control))
    intersections = []
    for k, key in enumerate(sorted(hd.intersections)):
        it = hd.intersections[key]
        controls = {t.control for t in truth if t.id in it.stop_line_ids}
        intersections.append(
            {
                "id": k + 1,
                "map_intersection_id": key,
                "center_m": np.round(it.center_m, 3).tolist(),
                "control": sorted(controls)[0] if len(controls) == 1 else ("mixed" if controls else "none"),
                "degree": 0,
                "stop_line_ids": list(it.stop_line_ids),
                "crosswalk_ids": [],
                "connector_ids": [],
            }
        )
    buildings = place_buildings(road, bounds, sidewalk_m, rng) if not road.is_empty else np.zeros((0, 6))
    trees = place_trees(road, buildings, bounds, sidewalk_m, rng) if not road.is_empty else np.zeros((0, 4))
    poles = place_poles(road, bounds, rng) if not road.is_empty else np.zeros((0, 3))
    cars = _parked_cars(road, hd, rng)
    lane_len = sum(hd.lanelets[i].length_m for i in road_ids)
    frame = hd.frame
    return World(
        seed=seed,
        style="from-map",
        origin_lat=float(frame.origin_lat) if frame.origin_lat is not None else 0.0,
        origin_lon=float(frame.origin_lon) if frame.origin_lon is not None else 0.0,
        bounds_m=bounds,
        surfaces=surfaces,
        paint=paint,
        stop_lines_truth=truth,
        intersections=intersections,
        buildings=buildings,
        trees=trees,
        poles=poles,
        parked_cars=cars,
        traffic_demand=TrafficDemand(max(4, int(round(lane_len / 90.0))), max(2, 2 * len(cross_ids))),
        crosswalk_paths=paths,
        crs=frame.crs,
        source_map=hd.source,
        extra={
            "sidewalk_m": round(sidewalk_m, 3),
            "lanelets": len(hd.lanelets),
            "frame_kind": frame.kind,
            "mgrs_code": frame.mgrs_code,
        },
    )


def _parked_cars(road: BaseGeometry, hd: HDMap, rng: np.random.Generator) -> FloatArray:
    """Cars parked at the kerb, just off the road, away from stop lines and crossings."""
    if road.is_empty:
        return np.zeros((0, 5))
    keep_clear = unary_union(
        [LineString(s.xy_m).buffer(15.0) for s in hd.stop_lines.values()]
        + [_lanelet_poly(hd, i).buffer(8.0) for i, lt in hd.lanelets.items() if lt.tags.get("subtype") == "crosswalk"]
    )
    lines = []
    for p in polygons_of(road.buffer(1.15, quad_segs=2)):
        for ring in [p.exterior, *p.interiors]:
            rest = (
                LineString(ring.coords).difference(keep_clear) if not keep_clear.is_empty else LineString(ring.coords)
            )
            for g in getattr(rest, "geoms", [rest]):
                if isinstance(g, LineString) and g.length > 12.0:
                    lines.append(np.asarray(g.coords, dtype=np.float64)[:, :2])
    return place_parked_cars(lines, rng, fill=0.25)


def simulate_world_from_map(
    map_path: str | Path, out_dir: str | Path, seed: int, config: Config | None = None
) -> World:
    """Copy MAP into DIR/map.osm (+ projector file), build the world around it and write world.json, map.geojson."""
    src = map_file_of(map_path)  # a map folder (maps/<name>) holds lanelet2_map.osm and its projector file
    hd = load_map(src, config, tolerant=True)
    world = build_world_from_map(hd, seed)
    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(d / "map.osm", src.read_bytes())
    src_yaml = src.parent / "map_projector_info.yaml"
    yaml_text = src_yaml.read_text(encoding="utf-8") if src_yaml.is_file() else projector_yaml(hd.frame)
    write_text_atomic(d / "map_projector_info.yaml", yaml_text)
    if hd.frame.crs is not None:
        lines = [(s.id, s.xy_m, {"intersection_id": s.intersection_id}) for s in world.stop_lines_truth]
        write_text_atomic(d / "map.geojson", stop_lines_geojson(lines, hd.frame))
    write_text_atomic(d / "world.json", world_json_text(world))
    return world
