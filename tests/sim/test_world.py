"""Synthetic towns: valid Lanelet2 maps, stop lines at approach ends, paint, determinism."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import LineString, Polygon
from shapely.ops import unary_union

from mapcheck.cli import main
from mapcheck.geo import MapFrame
from mapcheck.hdmap import load_map
from mapcheck.sim.control import build_roadmap
from mapcheck.sim.raster import rasterize
from mapcheck.sim.realistic import build_roadmap_realistic
from mapcheck.sim.scene import Material
from mapcheck.sim.synth import generate_world, simulate_world, write_world
from mapcheck.sim.towns import STYLES, build_network, min_arm_gap_deg
from mapcheck.sim.world import load_world

lanelet2 = pytest.importorskip("lanelet2")

SIZE_M = 260.0


@pytest.fixture(scope="module", params=STYLES)
def town(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> tuple[str, Path]:
    out = tmp_path_factory.mktemp(f"w_{request.param}")
    simulate_world(out, seed=5, style=request.param, size_m=SIZE_M)
    return request.param, out


def _ll_map(path: Path) -> object:
    proj = lanelet2.projection.UtmProjector(lanelet2.io.Origin(49.0, 8.4))
    m, errors = lanelet2.io.loadRobust(str(path), proj)
    assert errors == []
    return m


def test_files_and_projector(town: tuple[str, Path]) -> None:
    _, d = town
    for name in ("map.osm", "map.geojson", "world.json", "map_projector_info.yaml"):
        assert (d / name).is_file()
    yaml_text = (d / "map_projector_info.yaml").read_text()
    assert "projector_type: TransverseMercator" in yaml_text and "vertical_datum: WGS84" in yaml_text
    gj = json.loads((d / "map.geojson").read_text())
    world = load_world(d)
    assert gj["type"] == "FeatureCollection"
    assert sorted(f["properties"]["id"] for f in gj["features"]) == sorted(s.id for s in world.stop_lines_truth)
    # geojson coordinates are WGS84 and round-trip to the map frame within 1 mm
    frame = MapFrame.transverse_mercator(49.0, 8.4)
    by_id = {s.id: s for s in world.stop_lines_truth}
    for f in gj["features"]:
        xy = frame.from_wgs84(np.array(f["geometry"]["coordinates"]))
        assert np.abs(xy - by_id[f["properties"]["id"]].xy_m).max() < 1e-3


def test_lanelet2_library_loads_and_routes(town: tuple[str, Path]) -> None:
    style, d = town
    m = _ll_map(d / "map.osm")
    world = load_world(d)
    stop_ways = [ls for ls in m.lineStringLayer if ls.attributes["type"] == "stop_line"]
    assert len(stop_ways) == len(world.stop_lines_truth) > 0
    n_lanelets = sum(1 for _ in m.laneletLayer)
    assert n_lanelets == world.extra["lanelets"]
    rules = lanelet2.traffic_rules.create(
        lanelet2.traffic_rules.Locations.Germany, lanelet2.traffic_rules.Participants.Vehicle
    )
    graph = lanelet2.routing.RoutingGraph(m, rules)
    assert list(graph.checkValidity()) == []
    # lanes dead-end (no following / no previous lanelet in Lanelet2's routing graph) only at the world edge
    xy_of = _node_xy(d / "map.osm")
    for ll in m.laneletLayer:
        if ll.attributes["subtype"] != "road":
            continue
        if not graph.following(ll):
            end = 0.5 * (xy_of[ll.leftBound[-1].id] + xy_of[ll.rightBound[-1].id])
            assert np.abs(end).max() == pytest.approx(SIZE_M / 2, abs=3.0), ll.id
        if not graph.previous(ll):
            start = 0.5 * (xy_of[ll.leftBound[0].id] + xy_of[ll.rightBound[0].id])
            assert np.abs(start).max() == pytest.approx(SIZE_M / 2, abs=3.0), ll.id
    # every stop line is the ref_line of exactly one traffic_light / traffic_sign element
    refs: dict[int, int] = {}
    for reg in m.regulatoryElementLayer:
        for line in reg.parameters["ref_line"]:
            refs[line.id] = refs.get(line.id, 0) + 1
        assert reg.attributes["subtype"] in ("traffic_light", "traffic_sign")
    assert sorted(refs) == sorted(s.id for s in world.stop_lines_truth)
    assert set(refs.values()) == {1}
    del style


def test_topology_dead_ends_only_at_world_edge() -> None:
    for style in STYLES:
        net = build_network(2, style, SIZE_M)
        builder = build_roadmap_realistic if style == "realistic" else build_roadmap
        rm = builder(net, np.random.default_rng(0))
        boundary = {j for j, jn in net.junctions.items() if jn.boundary}
        starts = {(lt.left_nodes[0], lt.right_nodes[0]) for lt in rm.lanes if lt.kind != "crosswalk"}
        ends = {(lt.left_nodes[-1], lt.right_nodes[-1]) for lt in rm.lanes if lt.kind != "crosswalk"}
        for lt in rm.lanes:
            if lt.kind == "crosswalk":
                continue
            has_succ = (lt.left_nodes[-1], lt.right_nodes[-1]) in starts
            has_pred = (lt.left_nodes[0], lt.right_nodes[0]) in ends
            assert has_succ or lt.ends_at in boundary, (style, lt.id, lt.kind)
            assert has_pred or lt.starts_at in boundary, (style, lt.id, lt.kind)


def _node_xy(path: Path) -> dict[int, np.ndarray]:
    import xml.etree.ElementTree as ET

    frame = MapFrame.transverse_mercator(49.0, 8.4)
    nodes = [
        (int(n.get("id")), float(n.get("lon")), float(n.get("lat"))) for n in ET.parse(path).getroot().iter("node")
    ]
    xy = frame.from_wgs84(np.array([[lon, lat] for _, lon, lat in nodes]))
    return {i: xy[k] for k, (i, _, _) in enumerate(nodes)}


def test_stop_lines_span_approach_at_lanelet_end(town: tuple[str, Path]) -> None:
    style, d = town
    if style == "realistic":
        pytest.skip("realistic lines sit up to 13 m before the lanelet end, skewed: tests/test_realistic_style.py")
    world = load_world(d)
    m = _ll_map(d / "map.osm")
    xy_of = _node_xy(d / "map.osm")
    hd = load_map(d / "map.osm")
    road = unary_union([Polygon(r[0], r[1:]) for s in world.surfaces if s.material == "asphalt" for r in s.polygons])
    assert hd.frame.crs == world.frame.crs
    for s in world.stop_lines_truth:
        assert s.id in hd.stop_lines
        sl = hd.stop_lines[s.id]
        assert np.abs(sl.xy_m - s.xy_m).max() < 1e-3
        assert sl.referenced
        assert set(sl.referencing_lanelet_ids) == set(s.lanelet_ids)
        line = LineString(s.xy_m)
        width = 0.0
        for lid in s.lanelet_ids:
            ll = m.laneletLayer[lid]  # lanelet2's own orientation of the lanelet
            p_left, p_right = xy_of[ll.leftBound[-1].id], xy_of[ll.rightBound[-1].id]
            # the approach lane's exit edge lies on the line ...
            assert line.distance(_pt(p_left)) < 0.01 and line.distance(_pt(p_right)) < 0.01
            width += float(np.linalg.norm(p_left - p_right))
            # ... and the lane drives towards it: its centerline ends there, coming from behind the line
            start = 0.5 * (xy_of[ll.leftBound[0].id] + xy_of[ll.rightBound[0].id])
            assert line.distance(_pt(start)) > 5.0
        assert abs(line.length - width) < 0.02  # it spans all lanes of the approach
        assert road.buffer(0.05).contains(line)


def _pt(p: np.ndarray) -> object:
    from shapely.geometry import Point

    return Point(float(p[0]), float(p[1]))


def test_controls_crosswalks_and_faint_lines(town: tuple[str, Path]) -> None:
    style, d = town
    world = load_world(d)
    controls = [i["control"] for i in world.intersections]
    assert "none" in controls and any(c != "none" for c in controls)
    for inter in world.intersections:
        if inter["control"] == "none":
            assert inter["stop_line_ids"] == []
        else:
            # every approach (realistic: one-way exits have none, split approaches one line per lane)
            assert len(inter["stop_line_ids"]) == inter["degree"] or (style == "realistic" and inter["stop_line_ids"])
    vis = np.array([s.visibility for s in world.stop_lines_truth])
    assert ((vis >= 0) & (vis <= 1)).all()
    assert (vis < 0.3).sum() == round(0.25 * len(vis))
    with_zebra = [s for s in world.stop_lines_truth if s.crosswalk_lanelet_id]
    assert with_zebra
    paths = {c.id: c for c in world.crosswalk_paths}
    for s in with_zebra:
        # the zebra lies just beyond the line: 1-2 m past it, on the far side from the approach
        c = paths[s.crosswalk_lanelet_id]
        dist = LineString(s.xy_m).distance(LineString(c.xy_m))
        assert 0.9 < dist < (14.0 if style == "realistic" else 4.0), (style, dist)  # realistic: gaps up to 9.5 m
    if style in ("irregular", "suburban"):
        assert any(i["degree"] == 3 for i in world.intersections)
    if style == "arterial":
        hd = load_map(d / "map.osm")
        assert any(lt.tags.get("turn_direction") == "left" for lt in hd.lanelets.values())


def test_scene_rasters(town: tuple[str, Path]) -> None:
    _, d = town
    world = load_world(d)
    sc = rasterize(world, resolution_m=0.2)
    assert sc.material.dtype == np.uint8 and sc.paint.dtype == np.uint8
    assert sc.material.shape == (int(SIZE_M / 0.2), int(SIZE_M / 0.2))
    mats = set(np.unique(sc.material).tolist())
    assert {int(Material.ASPHALT), int(Material.CONCRETE), int(Material.GRASS)} <= mats
    asphalt = sc.material == Material.ASPHALT
    assert np.allclose(sc.ground_z_m[asphalt], 0.0)
    assert np.allclose(sc.ground_z_m[sc.material == Material.CONCRETE], 0.12, atol=1e-3)
    # stop-line paint intensity follows its visibility
    for s in world.stop_lines_truth[:6]:
        mid = s.xy_m.mean(axis=0, keepdims=True)
        r, c, inside = sc.cell_of(mid)
        assert inside.all()
        assert abs(int(sc.paint[r[0], c[0]]) - round(255 * s.visibility)) <= 1
    assert sc.boxes.shape[1] == 8 and len(sc.boxes) > 0 and len(sc.cylinders) > 0
    # parked cars and buildings stay off the drivable lanes
    road = unary_union([Polygon(r[0], r[1:]) for s in world.surfaces if s.material == "asphalt" for r in s.polygons])
    for b in world.buildings:
        assert road.distance(_pt(b[:2])) > 2.0
    cropped = rasterize(world, resolution_m=0.1, bounds_m=(-20.0, -20.0, 20.0, 20.0))
    assert cropped.material.shape == (400, 400)


def test_parked_cars_off_travel_lanes() -> None:
    world, osm = generate_world(11, "grid", SIZE_M)
    assert len(world.parked_cars) > 0
    lanes = []
    for rel in osm.relations.values():
        if rel.tags.get("type") == "lanelet" and rel.tags.get("subtype") == "road":
            left = [r for t, r, role in rel.members if role == "left"][0]
            right = [r for t, r, role in rel.members if role == "right"][0]
            lxy, rxy = osm.way_xy(left), osm.way_xy(right)
            if np.linalg.norm(lxy[0] - rxy[0]) > np.linalg.norm(lxy[0] - rxy[-1]):
                rxy = rxy[::-1]
            lanes.append(Polygon(np.concatenate([lxy, rxy[::-1]])).buffer(0))
    travel = unary_union(lanes)
    for car in world.parked_cars:
        assert travel.distance(_pt(car[:2])) > 0.5


def test_intersection_angles_irregular() -> None:
    net = build_network(4, "irregular", 600.0)
    gaps = [min_arm_gap_deg(net, j) for j in net.intersections()]
    assert min(gaps) >= 59.0
    four_way = [j for j in net.intersections() if net.degree(j) == 4]
    assert four_way
    assert any(abs(g - 90.0) > 8.0 for g in gaps)  # angled crossings, not only right angles


def test_determinism(tmp_path: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    wa, oa = generate_world(9, "arterial", SIZE_M)
    write_world(a, wa, oa)
    wb, ob = generate_world(9, "arterial", SIZE_M)
    write_world(b, wb, ob)
    for name in ("map.osm", "world.json", "map.geojson"):
        assert (a / name).read_bytes() == (b / name).read_bytes()
    assert load_world(a).to_json() == wa.to_json()  # world.json round-trips
    wc, _ = generate_world(10, "arterial", SIZE_M)
    assert wc.to_json() != wa.to_json()


def test_cli_world(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "w"
    rc = main(
        [
            "simulate",
            "world",
            "--seed",
            "3",
            "--style",
            "grid",
            "--size",
            "200",
            "--origin",
            "48.1,11.5",
            "--out",
            str(out),
            "--json",
        ]
    )
    assert rc == 0
    facts = json.loads(capsys.readouterr().out)
    assert facts["origin"] == {"lat": 48.1, "lon": 11.5}
    hd = load_map(out / "map.osm")
    assert hd.frame.origin_lat == pytest.approx(48.1) and len(hd.stop_lines) == facts["stop_lines"]
    assert main(["simulate", "world", "--style", "grid", "--out", str(out)]) == 2
    assert "--seed" in capsys.readouterr().err
    assert main(["simulate", "world", "--seed", "1", "--size", "10", "--out", str(out)]) == 2


@pytest.mark.slow
def test_default_size_has_many_intersections(tmp_path: Path) -> None:
    for style in STYLES:
        world, _ = generate_world(1, style)
        assert len(world.intersections) >= 12
        assert sum(1 for i in world.intersections if i["control"] == "none") >= 1
        assert world.bounds_m == (-500.0, -500.0, 500.0, 500.0)


def test_reader_orients_lanelets_like_lanelet2(town: tuple[str, Path]) -> None:
    style, d = town
    min_cos = np.cos(np.radians(39.0)) if style == "realistic" else 0.99  # realistic lines skew up to 38 degrees
    world = load_world(d)
    hd = load_map(d / "map.osm")
    for s in world.stop_lines_truth:
        sl = hd.stop_lines[s.id]
        chord = s.xy_m[-1] - s.xy_m[0]  # left end -> right end: travel is this turned left
        travel = np.array([-chord[1], chord[0]]) / np.linalg.norm(chord)
        assert np.cos(sl.heading_rad - np.arctan2(travel[1], travel[0])) > min_cos, s.id
        assert set(sl.lanelet_ids) == set(s.lanelet_ids), s.id


def test_curved_towns_bow_every_road_and_keep_four_way_crossings() -> None:
    net = build_network(41, "curved", 400.0)
    inner = [r for r in net.roads if not (net.junctions[r.a].boundary or net.junctions[r.b].boundary)]
    chord = [np.hypot(*(r.centerline_m[-1] - r.centerline_m[0])) for r in inner]
    bow = []
    for r, c in zip(inner, chord, strict=True):  # largest distance of the centerline from its chord
        d, u = r.centerline_m - r.centerline_m[0], (r.centerline_m[-1] - r.centerline_m[0]) / c
        bow.append(np.max(np.abs(d[:, 0] * u[1] - d[:, 1] * u[0])))
    assert np.mean(np.array(bow) > 0.02 * np.array(chord)) > 0.5  # most interior roads curve
    gaps = [min_arm_gap_deg(net, j) for j in net.intersections()]
    assert min(gaps) >= 59.0 and any(g < 80.0 for g in gaps)  # oblique, never sharper than 60 degrees
    assert all(net.degree(j) == 4 for j in net.intersections())  # unlike irregular: no roads dropped


def test_suburban_towns_have_t_junctions_on_a_straight_right_angled_lattice() -> None:
    net = build_network(61, "suburban", 400.0)
    degrees = [net.degree(j) for j in net.intersections()]
    assert degrees.count(3) >= 4 and degrees.count(4) >= 2  # roads dropped: T-junctions beside crossings
    inner = [j for j, jn in net.junctions.items() if not jn.boundary]
    assert min(net.degree(j) for j in inner) >= 3  # a drop never leaves a bend or a dead end inside the town
    for r in net.roads:  # straight roads along the lattice axes: neither sheared, jittered nor bowed
        d = r.centerline_m[-1] - r.centerline_m[0]
        assert min(abs(d[0]), abs(d[1])) < 1e-6 * np.hypot(*d)
        assert np.allclose(r.centerline_m, np.linspace(r.centerline_m[0], r.centerline_m[-1], len(r.centerline_m)))
    assert [net.degree(j) for j in build_network(61, "suburban", 400.0).intersections()] == degrees  # seeded
