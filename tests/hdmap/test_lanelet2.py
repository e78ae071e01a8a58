from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from mapcheck.cli import main
from mapcheck.errors import GeoError, MapError
from mapcheck.geo import MapFrame
from mapcheck.hdmap import load_map, write_geojson

from .osm_fixtures import OsmBuilder, crossing


@pytest.fixture()
def crossing_map(tmp_path: Path) -> tuple[Path, dict[str, int]]:
    b = OsmBuilder()
    ids = crossing(b)
    return b.write(tmp_path / "x.osm"), ids


def test_stop_lines_lanelets_and_references(crossing_map: tuple[Path, dict[str, int]]) -> None:
    path, ids = crossing_map
    m = load_map(path)
    assert len(m.stop_lines) == 5
    assert len(m.lanelets) == 8
    for k in range(4):
        sl = m.stop_lines[ids[f"stop{k}"]]
        assert sl.referenced and sl.regulatory_element_ids == (ids[f"reg{k}"],)
        assert sl.lanelet_ids == (ids[f"approach{k}"],)
        assert sl.length_m == pytest.approx(3.5, abs=1e-3)
        expected = math.radians(90 * k)
        assert math.cos(sl.heading_rad - expected) == pytest.approx(1.0, abs=1e-6)
        assert m.lanelets[ids[f"approach{k}"]].successors == (ids[f"connector{k}"],)
    far = m.stop_lines[ids["far_stop"]]
    assert not far.referenced and far.lanelet_ids == ()
    assert m.implicit_stop_lines == ()


def test_intersections_group_by_topology_and_are_stable(crossing_map: tuple[Path, dict[str, int]]) -> None:
    path, ids = crossing_map
    m = load_map(path)
    groups = sorted(i.stop_line_ids for i in m.intersections.values())
    assert groups == [tuple(sorted(ids[f"stop{k}"] for k in range(4))), (ids["far_stop"],)]
    assert {s.intersection_id for s in m.stop_lines.values()} == set(m.intersections)
    assert load_map(path).intersections.keys() == m.intersections.keys()


def test_shared_regulatory_element_references_many_lines(tmp_path: Path) -> None:
    b = OsmBuilder()
    ids = crossing(b, shared_reg=True)
    m = load_map(b.write(tmp_path / "s.osm"))
    regs = {m.stop_lines[ids[f"stop{k}"]].regulatory_element_ids for k in range(4)}
    assert len(regs) == 1 and len(next(iter(regs))) == 1
    assert all(m.stop_lines[ids[f"stop{k}"]].referencing_lanelet_ids for k in range(4))


def test_one_line_referenced_by_several_elements(tmp_path: Path) -> None:
    b = OsmBuilder()
    stop = b.way([(0, 0), (0, 3)], type="stop_line")
    r1 = b.relation([("way", "ref_line", stop)], type="regulatory_element", subtype="traffic_light")
    r2 = b.relation([("way", "ref_line", stop)], type="regulatory_element", subtype="right_of_way")
    m = load_map(b.write(tmp_path / "m.osm"))
    assert m.stop_lines[stop].regulatory_element_ids == tuple(sorted((r1, r2)))


@pytest.mark.parametrize("quote", ['"', "'"])
@pytest.mark.parametrize("mode", ["latlon", "local_mgrs", "both", "local_only"])
def test_coordinate_variants(tmp_path: Path, quote: str, mode: str) -> None:
    frame = MapFrame.mgrs("54SVE") if mode != "latlon" else MapFrame.transverse_mercator(49.0, 8.4)
    b = OsmBuilder(frame)
    x0, y0 = (3700.0, 73700.0) if mode != "latlon" else (0.0, 0.0)
    stop = b.way([(x0, y0), (x0 + 3.0, y0 + 4.0)], type="stop_line")
    path = b.write(
        tmp_path / "m.osm",
        latlon=mode in ("latlon", "both", "local_mgrs"),
        local=mode != "latlon",
        quote=quote,
        mgrs="54SVE037737" if mode in ("local_mgrs", "local_only") else None,
        ele=True,
    )
    m = load_map(path)
    sl = m.stop_lines[stop]
    assert sl.length_m == pytest.approx(5.0, abs=1e-3)
    if mode == "local_only":
        assert m.frame.crs is None
        assert sl.xy_m[0] == pytest.approx([x0, y0])
        with pytest.raises(GeoError, match="--local-crs"):
            write_geojson(m, tmp_path / "o.geojson")
    elif mode == "latlon":
        assert m.frame.kind == "tmerc"
    else:
        assert m.frame.kind == "mgrs"
        assert sl.xy_m[0] == pytest.approx([x0, y0], abs=1e-3)
        assert not m.problems


def test_local_latlon_disagreement_is_reported(tmp_path: Path) -> None:
    b = OsmBuilder(MapFrame.mgrs("54SVE"))
    b.way([(3700.0, 73700.0), (3703.0, 73700.0)], type="stop_line")
    path = b.write(tmp_path / "m.osm", latlon=True, local=True, mgrs="54SVE")
    text = path.read_text().replace('v="3700.0000"', 'v="3700.5000"')
    path.write_text(text)
    m = load_map(path)
    assert any(p.code == "node.local_latlon_mismatch" for p in m.problems)


def test_local_crs_georeferences_local_map(tmp_path: Path) -> None:
    b = OsmBuilder(MapFrame.local())
    b.way([(0.0, 0.0), (3.0, 0.0)], type="stop_line")
    path = b.write(tmp_path / "m.osm", latlon=False, local=True)
    crs = "+proj=tmerc +lat_0=49 +lon_0=8.4 +k=1 +x_0=0 +y_0=0 +ellps=WGS84 +units=m +no_defs"
    m = load_map(path, local_crs=crs)
    out = tmp_path / "o.geojson"
    write_geojson(m, out)
    coords = json.loads(out.read_text())["features"][0]["geometry"]["coordinates"]
    assert coords[0] == pytest.approx([8.4, 49.0], abs=1e-9)


def test_implicit_stop_line_from_lanelet_end(tmp_path: Path) -> None:
    b = OsmBuilder()
    light = b.way([(0, 5), (0, 6)], type="traffic_light")
    reg = b.relation([("way", "refers", light)], type="regulatory_element", subtype="traffic_light")
    lb = b.way([(-20, 0), (0, 0)], type="line_thin")
    rb = b.way([(-20, -3), (0, -3)], type="line_thin")
    lt = b.lanelet(lb, rb, (reg,))
    m = load_map(b.write(tmp_path / "m.osm"))
    assert m.stop_lines == {}
    assert len(m.implicit_stop_lines) == 1
    imp = m.implicit_stop_lines[0]
    assert imp.lanelet_id == lt and imp.regulatory_element_id == reg
    assert imp.xy_m == pytest.approx(np.array([[0, 0], [0, -3]]), abs=1e-6)


def test_geojson_round_trip(crossing_map: tuple[Path, dict[str, int]], tmp_path: Path) -> None:
    path, _ = crossing_map
    m = load_map(path)
    out = tmp_path / "m.geojson"
    write_geojson(m, out)
    doc = json.loads(out.read_text())
    assert doc["type"] == "FeatureCollection" and len(doc["features"]) == 5
    g = load_map(out)
    assert sorted(g.stop_lines) == sorted(m.stop_lines)
    for sid, sl in m.stop_lines.items():
        back = g.frame.to_wgs84(g.stop_lines[sid].xy_m)
        assert back == pytest.approx(m.frame.to_wgs84(sl.xy_m), abs=1e-8)
        assert g.stop_lines[sid].length_m == pytest.approx(sl.length_m, abs=1e-3)


def test_cli_map_info_json(crossing_map: tuple[Path, dict[str, int]], capsys: pytest.CaptureFixture[str]) -> None:
    path, _ = crossing_map
    assert main(["map", "info", str(path), "--json"]) == 0
    facts = json.loads(capsys.readouterr().out)
    assert facts["stop_lines"]["total"] == 5
    assert facts["stop_lines"]["referenced"] == 4 and facts["stop_lines"]["unreferenced"] == 1
    assert facts["intersections"]["total"] == 2 and facts["lanelets"] == 8
    assert facts["origin"]["lat"] == pytest.approx(49.0, abs=0.01)
    import pyproj

    pyproj.CRS.from_user_input(facts["crs"])
    assert len(facts["bounds_m"]) == 4


def test_projector_file_beside_the_map_sets_the_frame(tmp_path: Path) -> None:
    b = OsmBuilder(MapFrame.transverse_mercator(48.1, 11.5))
    stop = b.way([(10.0, 20.0), (13.0, 20.0)], type="stop_line")
    path = b.write(tmp_path / "m.osm")
    (tmp_path / "map_projector_info.yaml").write_text(
        "projector_type: TransverseMercator\nvertical_datum: WGS84\nmap_origin:\n  latitude: 48.1\n"
        "  longitude: 11.5\n  altitude: 0.0\n"
    )
    m = load_map(path)
    assert m.frame_rule == "projector_file"
    assert m.stop_lines[stop].xy_m[0] == pytest.approx([10.0, 20.0], abs=1e-4)


def test_bad_origin_is_a_clear_error(
    crossing_map: tuple[Path, dict[str, int]], capsys: pytest.CaptureFixture[str]
) -> None:
    path, _ = crossing_map
    assert main(["map", "info", str(path), "--origin", "north"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("mapcheck: error: invalid origin") and err.count("\n") == 1
    with pytest.raises(MapError):
        load_map(path.with_suffix(".txt").write_text("hello") and path.with_suffix(".txt"))
