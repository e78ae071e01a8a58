"""Fault 4 (a, b): maps with a UTF-8 BOM, and maps across the antimeridian."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mapcheck.geo import MapFrame
from mapcheck.hdmap import load_map
from mapcheck.hdmap.frames import lon_centre
from tests.hdmap.osm_fixtures import OsmBuilder, crossing

BOM = b"\xef\xbb\xbf"


def _geojson(path: Path, lines: dict[int, list[list[float]]], bom: bool = False) -> Path:
    feats = [{"type": "Feature", "properties": {"id": i}, "geometry": {"type": "LineString", "coordinates": c}}
             for i, c in lines.items()]
    data = json.dumps({"type": "FeatureCollection", "features": feats}).encode()
    path.write_bytes((BOM if bom else b"") + data)
    return path


def test_lanelet2_osm_with_bom_loads(tmp_path: Path) -> None:
    b = OsmBuilder()
    ids = crossing(b)
    plain = b.write(tmp_path / "plain.osm")
    bom = tmp_path / "bom.osm"
    bom.write_bytes(BOM + plain.read_bytes())
    assert set(load_map(bom).stop_lines) == set(load_map(plain).stop_lines) >= {ids["stop0"]}


def test_geojson_with_bom_loads(tmp_path: Path) -> None:
    hd = load_map(_geojson(tmp_path / "m.geojson", {7: [[8.4, 49.0], [8.40005, 49.0]]}, bom=True))
    assert set(hd.stop_lines) == {7}


def test_lon_centre_shortest_arc() -> None:
    assert lon_centre(np.array([8.0, 9.0])) == pytest.approx(8.5)
    assert abs(lon_centre(np.array([179.99, -179.99]))) == pytest.approx(180.0)
    assert lon_centre(np.array([179.0, -178.0])) == pytest.approx(-179.5)
    assert lon_centre(np.array([-10.0, 170.0, 175.0])) == pytest.approx(-100.0)  # the arc 170 -> 180 -> -10


def test_geojson_across_antimeridian_gets_a_near_origin(tmp_path: Path) -> None:
    line = [[179.9999, -16.5], [-179.9999, -16.5]]  # about 21 m long, across 180 deg
    hd = load_map(_geojson(tmp_path / "fiji.geojson", {1: line}))
    xy = hd.stop_lines[1].xy_m
    assert np.abs(xy).max() < 100.0, xy  # metres from the origin, not 20,000 km
    assert hd.stop_lines[1].length_m == pytest.approx(21.3, abs=0.5)


def test_lanelet2_across_antimeridian(tmp_path: Path) -> None:
    b = OsmBuilder(MapFrame.transverse_mercator(-16.5, 180.0))
    ids = crossing(b)
    hd = load_map(b.write(tmp_path / "fiji.osm"))
    sl = hd.stop_lines[ids["stop0"]]
    assert np.abs(sl.xy_m).max() < 1000.0
    assert sl.length_m == pytest.approx(3.5, abs=0.01)
