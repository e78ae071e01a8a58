from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mapcheck.cli import main
from mapcheck.hdmap import load_map

COUNTS = {
    "fzi_mapping_example.osm": (28, 4, 371),
    "autoware_core_test_utils_lanelet2_map.osm": (9, 9, 48),
    "autoware_core_2km_test.osm": (0, 0, 160),
    "tier4_validator_stop_line__stop_line_with_traffic_sign.osm": (1, 1, 1),
    "tier4_validator_stop_line__stop_line_without_regulatory_elements.osm": (1, 0, 1),
}


@pytest.mark.parametrize("name", sorted(COUNTS))
def test_real_maps_counts(realdata: Path, name: str, capsys: pytest.CaptureFixture[str]) -> None:
    total, referenced, lanelets = COUNTS[name]
    m = load_map(realdata / "maps" / name)
    assert len(m.stop_lines) == total
    assert sum(s.referenced for s in m.stop_lines.values()) == referenced
    assert len(m.lanelets) == lanelets
    assert sorted(sid for i in m.intersections.values() for sid in i.stop_line_ids) == sorted(m.stop_lines)
    assert main(["map", "info", str(realdata / "maps" / name), "--json"]) == 0
    facts = json.loads(capsys.readouterr().out)
    assert facts["stop_lines"]["total"] == total


def test_autoware_local_coordinates_agree_with_latlon(realdata: Path) -> None:
    m = load_map(realdata / "maps" / "autoware_core_test_utils_lanelet2_map.osm")
    assert m.frame.kind == "mgrs" and m.frame.mgrs_code == "54SVE"
    assert not [p for p in m.problems if p.code == "node.local_latlon_mismatch"]
    # every Autoware stop line stops exactly one approach lanelet
    assert all(len(s.lanelet_ids) == 1 for s in m.stop_lines.values())


def test_local_only_map_needs_local_crs(realdata: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = realdata / "maps" / "autoware_core_2km_test.osm"
    m = load_map(path)
    assert m.frame.crs is None
    assert np.isfinite(m.bounds_m).all() and m.bounds_m[2] - m.bounds_m[0] > 1000
    assert main(["map", "export", str(path), "--out", str(tmp_path / "o.geojson")]) == 2
    assert "--local-crs" in capsys.readouterr().err
    assert not (tmp_path / "o.geojson").exists()


def test_fzi_export_is_wgs84_near_karlsruhe(realdata: Path, tmp_path: Path) -> None:
    out = tmp_path / "fzi.geojson"
    assert main(["map", "export", str(realdata / "maps" / "fzi_mapping_example.osm"), "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    coords = np.array([c for f in doc["features"] for c in f["geometry"]["coordinates"]])
    assert len(doc["features"]) == 28
    assert np.all(np.abs(coords[:, 0] - 8.42) < 0.05) and np.all(np.abs(coords[:, 1] - 49.0) < 0.05)


def test_fzi_lanelets_have_left_bound_on_the_left(realdata: Path) -> None:
    m = load_map(realdata / "maps" / "fzi_mapping_example.osm")
    wrong = 0
    for lt in m.lanelets.values():
        d = lt.centerline_m[-1] - lt.centerline_m[0]
        side = lt.left_m.mean(axis=0) - lt.right_m.mean(axis=0)
        wrong += int(d[0] * side[1] - d[1] * side[0] < 0)
    assert wrong == 0
