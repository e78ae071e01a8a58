"""maps/: the shipped real maps in the map-team layout (lanelet2_map.osm + map_projector_info.yaml)."""

from __future__ import annotations

import hashlib
import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from mapcheck.cli import main
from mapcheck.errors import MapError
from mapcheck.hdmap import load_map
from mapcheck.hdmap.frames import read_projector_info

MAPS = Path(__file__).resolve().parents[1] / "maps"
# folder -> (stop lines, lanelets, intersections, projector_type, source repository)
SHIPPED = {
    "kashiwanoha_traffic_sign": (10, 21, 3, "MGRS", "autowarefoundation/autoware_core"),
    "waterloo_avin_test_track": (6, 145, 3, "TransverseMercator", "rodrigoqueiroz/geoscenarioserver"),
    "tartu_roosi": (30, 633, 23, "TransverseMercator", "UT-ADL/autoware_mini"),
}
MACHINE_PATH = re.compile(r"(?<![\w.])/(?:work|home|root|Users)/")


def test_maps_holds_exactly_the_listed_map_folders() -> None:
    assert sorted(p.name for p in MAPS.iterdir() if p.is_dir() and p.name != "LICENSES") == sorted(SHIPPED)
    for name in SHIPPED:
        assert sorted(p.name for p in (MAPS / name).iterdir()) == ["lanelet2_map.osm", "map_projector_info.yaml"]


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_every_map_folder_loads_with_its_stop_lines(name: str) -> None:
    stop_lines, lanelets, intersections, _, _ = SHIPPED[name]
    m = load_map(MAPS / name)
    assert m.source == str(MAPS / name / "lanelet2_map.osm")
    assert (len(m.stop_lines), len(m.lanelets), len(m.intersections)) == (stop_lines, lanelets, intersections)
    assert not m.problems
    w, s, e, n = m.bounds_m
    assert 0 < e - w < 5000 and 0 < n - s < 5000


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_projector_file_pins_the_frame_the_map_gets_without_it(name: str, tmp_path: Path) -> None:
    kind = SHIPPED[name][3]
    info = read_projector_info(MAPS / name / "lanelet2_map.osm")
    assert info is not None and info["projector_type"] == kind
    pinned = load_map(MAPS / name)
    assert pinned.frame_rule == "projector_file"
    bare = tmp_path / "lanelet2_map.osm"  # the map alone: mapcheck's default frame rule
    shutil.copyfile(MAPS / name / "lanelet2_map.osm", bare)
    default = load_map(bare, tolerant=True)
    assert default.frame.crs == pinned.frame.crs
    for sid, sl in pinned.stop_lines.items():
        assert np.abs(default.stop_lines[sid].xy_m - sl.xy_m).max() < 1e-6


def test_readme_and_notice_name_every_map_its_source_and_licence() -> None:
    readme = (MAPS / "README.md").read_text(encoding="utf-8")
    notice = (MAPS / "NOTICE").read_text(encoding="utf-8")
    for name, (*_, repo) in SHIPPED.items():
        digest = hashlib.sha256((MAPS / name / "lanelet2_map.osm").read_bytes()).hexdigest()
        assert f"`{name}`" in readme and digest in readme and repo in readme  # byte-for-byte as documented
        assert f"{name}/lanelet2_map.osm" in notice and repo in notice
    assert notice.count("Permission is hereby granted") == 2  # the two MIT maps
    assert "Copyright (c) 2023 University of Tartu Autonomous Driving Lab" in notice
    assert "Apache License, Version 2.0" in notice
    assert "Apache License" in (MAPS / "LICENSES" / "Apache-2.0.txt").read_text(encoding="utf-8")
    assert not MACHINE_PATH.search(readme + notice)


def test_cli_map_info_takes_a_map_folder(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["map", "info", str(MAPS / "tartu_roosi"), "--json"]) == 0
    facts = json.loads(capsys.readouterr().out)
    assert facts["stop_lines"]["total"] == 30 and facts["frame"]["rule"] == "projector_file"
    assert facts["origin"] == {"lat": 58.386, "lon": 26.73}


def test_folder_without_the_map_or_projector_file_is_a_one_line_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "map_projector_info.yaml").write_text("projector_type: MGRS\nmgrs_grid: 54SVE\n")
    assert main(["map", "info", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no lanelet2_map.osm" in err and str(tmp_path) in err
    no_yaml = tmp_path / "m"
    no_yaml.mkdir()
    shutil.copyfile(MAPS / "kashiwanoha_traffic_sign" / "lanelet2_map.osm", no_yaml / "lanelet2_map.osm")
    with pytest.raises(MapError, match="no map_projector_info.yaml"):
        load_map(no_yaml)
