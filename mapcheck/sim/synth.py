"""Synthetic towns end to end: layout -> Lanelet2 map -> world (paint, surfaces, objects) -> files in DIR."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from shapely.geometry import Polygon
from shapely.ops import unary_union

from mapcheck.geo import MapFrame
from mapcheck.io import write_text_atomic
from mapcheck.sim.control import build_roadmap
from mapcheck.sim.osm_writer import OsmBuilder, osm_xml, stop_lines_geojson, write_projector_yaml
from mapcheck.sim.realistic import build_roadmap_realistic
from mapcheck.sim.roadmap import RoadMap
from mapcheck.sim.scenery import (
    MEDIAN_Z_M,
    SIDEWALK_Z_M,
    place_buildings,
    place_parked_cars,
    place_poles,
    place_trees,
    polygons_of,
)
from mapcheck.sim.towns import Network, build_network
from mapcheck.sim.world import CrosswalkPath, PaintMark, StopLineTruth, Surface, TrafficDemand, World, world_json_text
from mapcheck.typing import FloatArray

DEFAULT_ORIGIN = (49.0, 8.4)
LANE_MARK_W_M = 0.12
DASH_M = (3.0, 6.0)


def _shift(net: Network, dx: float, dy: float) -> None:
    d = np.array([dx, dy])
    for j in net.junctions.values():
        j.xy_m = j.xy_m + d
    for r in net.roads:
        r.centerline_m = r.centerline_m + d


def _lane_paint(osm: OsmBuilder, rng: np.random.Generator) -> list[PaintMark]:
    out = []
    for wid in sorted(osm.ways):
        tags = osm.ways[wid].tags
        if tags.get("type") not in ("line_thin", "line_thick"):
            continue
        vis = float(rng.uniform(0.15, 0.45)) if rng.random() < 0.1 else float(rng.uniform(0.55, 1.0))
        width = LANE_MARK_W_M if tags["type"] == "line_thin" else 0.25
        dash = DASH_M if tags.get("subtype") == "dashed" else None
        out.append(PaintMark("dashed" if dash else "solid", osm.way_xy(wid), width, vis, dash, wid))
    return out


def stop_visibilities(n: int, rng: np.random.Generator, faint_fraction: float) -> FloatArray:
    """Per stop line paint visibility: ``round(faint_fraction * n)`` nearly invisible (< 0.3), the rest worn to new."""
    vis = rng.uniform(0.45, 1.0, size=n)
    faint = rng.permutation(n)[: int(round(faint_fraction * n))]
    vis[faint] = rng.uniform(0.02, 0.27, size=len(faint))
    return np.asarray(vis, dtype=np.float64)


def road_surface(rm: RoadMap) -> Polygon:
    """Union of all drivable lanelets, junction boxes and parking strips."""
    polys = [Polygon(np.concatenate([lt.left_xy, lt.right_xy[::-1]])) for lt in rm.lanes if lt.kind != "crosswalk"]
    polys += [Polygon(p) for p in rm.junction_polys.values()]
    polys += [Polygon(p) for p in rm.parking_polys]
    polys = [p if p.is_valid else p.buffer(0) for p in polys]
    return unary_union(polys).buffer(0.02, quad_segs=2).buffer(-0.02, quad_segs=2)


# long: the town's layers are built in one seeded sequence; splitting it would reorder the random draws
def generate_world(
    seed: int,
    style: str = "grid",
    size_m: float = 1000.0,
    origin: tuple[float, float] = DEFAULT_ORIGIN,
    faint_fraction: float = 0.25,
) -> tuple[World, OsmBuilder]:
    """A synthetic town and its true HD map (deterministic for the arguments)."""
    net = build_network(seed, style, size_m)
    _shift(net, -size_m / 2, -size_m / 2)
    rng = np.random.default_rng([seed, 7])
    rm = build_roadmap_realistic(net, rng) if style == "realistic" else build_roadmap(net, rng)
    frame = MapFrame.transverse_mercator(*origin)
    del frame
    half = size_m / 2
    bounds = (-half, -half, half, half)
    road = road_surface(rm)
    sidewalk_m = float(rng.uniform(2.5, 3.5))
    surfaces = [
        Surface("concrete", SIDEWALK_Z_M, _poly_rings(road.buffer(sidewalk_m, quad_segs=4))),
        Surface("asphalt", 0.0, _poly_rings(road)),
    ]
    if rm.median_polys:
        surfaces.append(Surface("grass", MEDIAN_Z_M, [[p] for p in rm.median_polys]))
    paint = _lane_paint(rm.osm, rng)
    vis = stop_visibilities(len(rm.stops), rng, faint_fraction)
    truth = []
    for s, v in zip(rm.stops, vis, strict=True):
        width = float(rng.uniform(0.3, 0.5))
        paint.append(PaintMark("stop_line", s.xy_m, width, float(v), None, s.way_id))
        truth.append(
            StopLineTruth(
                s.way_id, s.xy_m, float(v), width, s.junction, tuple(s.lanelet_ids), s.control, s.crosswalk_id
            )
        )
    for cw in rm.crosswalks:
        paint.append(
            PaintMark("zebra", cw.center_xy_m, cw.width_m, float(rng.uniform(0.4, 1.0)), (0.5, 0.5), cw.lanelet_id)
        )
    buildings = place_buildings(road, bounds, sidewalk_m, rng)
    trees = place_trees(road, buildings, bounds, sidewalk_m, rng)
    poles = place_poles(road, bounds, rng)
    if rm.signals:
        poles = np.concatenate([poles, np.array([[p[0], p[1], 4.5] for p, _ in rm.signals])])
    cars = place_parked_cars(rm.parking_lines, rng)
    lane_len = sum(
        float(np.sum(np.linalg.norm(np.diff(0.5 * (lt.left_xy + lt.right_xy), axis=0), axis=1)))
        for lt in rm.lanes
        if lt.kind == "lane"
    )
    demand = TrafficDemand(
        vehicles=max(4, int(round(lane_len / 90.0))),
        pedestrians=max(2, 2 * len(rm.crosswalks) + int(round(lane_len / 400.0))),
    )
    inters = []
    for jid in net.intersections():
        inters.append(
            {
                "id": jid,
                "center_m": np.round(net.junctions[jid].xy_m, 3).tolist(),
                "control": net.junctions[jid].control,
                "degree": net.degree(jid),
                "stop_line_ids": [s.way_id for s in rm.stops if s.junction == jid],
                "crosswalk_ids": [c.lanelet_id for c in rm.crosswalks if c.junction == jid],
                "connector_ids": [lt.id for lt in rm.lanes if lt.kind == "connector" and lt.junction == jid],
            }
        )
    world = World(
        seed=seed,
        style=style,
        origin_lat=float(origin[0]),
        origin_lon=float(origin[1]),
        bounds_m=bounds,
        surfaces=surfaces,
        paint=paint,
        stop_lines_truth=truth,
        intersections=inters,
        buildings=buildings,
        trees=trees,
        poles=poles,
        parked_cars=cars,
        traffic_demand=demand,
        crosswalk_paths=[CrosswalkPath(c.lanelet_id, c.path_xy_m, c.junction) for c in rm.crosswalks],
        extra={"sidewalk_m": round(sidewalk_m, 3), "size_m": size_m, "lanelets": len(rm.lanes)},
    )
    return world, rm.osm


def _poly_rings(geom: object) -> list[list[FloatArray]]:
    out = []
    for p in polygons_of(geom):  # type: ignore[arg-type]
        out.append([np.asarray(r.coords, dtype=np.float64)[:, :2] for r in [p.exterior, *p.interiors]])
    return out


def write_world(out_dir: str | Path, world: World, osm: OsmBuilder) -> list[Path]:
    """Write map.osm, map_projector_info.yaml, map.geojson and world.json into ``out_dir`` (each atomically)."""
    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    frame = world.frame
    write_text_atomic(d / "map.osm", osm_xml(osm, frame))
    write_projector_yaml(d / "map_projector_info.yaml", frame)
    lines = [
        (s.id, s.xy_m, {"intersection_id": s.intersection_id, "visibility": round(s.visibility, 4)})
        for s in world.stop_lines_truth
    ]
    write_text_atomic(d / "map.geojson", stop_lines_geojson(lines, frame))
    write_text_atomic(d / "world.json", world_json_text(world))
    return [d / n for n in ("map.osm", "map_projector_info.yaml", "map.geojson", "world.json")]


def simulate_world(
    out_dir: str | Path,
    seed: int,
    style: str = "grid",
    size_m: float = 1000.0,
    origin: tuple[float, float] = DEFAULT_ORIGIN,
) -> World:
    """Generate a synthetic town and write it to ``out_dir``."""
    world, osm = generate_world(seed, style, size_m, origin)
    write_world(out_dir, world, osm)
    return world
