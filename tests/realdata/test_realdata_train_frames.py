"""The training maps of realdata/maps/train: counts of its README, and the frame of the maps whose local_x/local_y
are not MGRS (CARLA towns measured from lat/lon 0,0; the Tartu maps in another projection)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import shapely
from shapely.geometry import Point, Polygon

from mapcheck.cli import main
from mapcheck.hdmap import HDMap, load_map
from mapcheck.hdmap.frames import node_coordinates
from mapcheck.hdmap.osm import parse_osm

# stop-line ways and lanelets, from the table of realdata/maps/train/README.md
TRAIN_COUNTS = {
    "ssv2_intersection_minato_tokyo.osm": (19, 62),
    "ssv2_four_track_highway_nishishinjuku.osm": (4, 36),
    "utadl_carla_Town01.osm": (36, 108),
    "utadl_carla_Town02.osm": (24, 72),
    "utadl_carla_Town03.osm": (36, 406),
    "utadl_tartu_roosi.osm": (30, 633),
    "utadl_tartu_demo_l.osm": (44, 891),
    "wato_carla_Town10HD_with_regulatory.osm": (18, 168),
    "geoscenario_waterloo_region.osm": (56, 707),
    "geoscenario_avin_test_track.osm": (6, 145),
    "autoware_core_pr327_traffic_sign_kashiwanoha.osm": (10, 21),
    "autoware_core_pr231_T-Shape.osm": (9, 14),
}

# rule, the --origin that reads the same lat/lon, approximate bounds_m (x0, y0, x1, y1)
FRAMES = {
    "utadl_carla_Town03.osm": ("utm_origin", "0,0", (-158.0, -209.4, 250.7, 216.8)),
    "wato_carla_Town10HD_with_regulatory.osm": ("utm_origin", "0,0", (-120.1, -145.6, 115.4, 74.4)),
    "utadl_tartu_roosi.osm": ("latlon_not_local", "58.386,26.729", (-378.8, -356.2, 331.2, 436.5)),
    "utadl_tartu_demo_l.osm": ("latlon_not_local", "58.386,26.729", (-1031.8, -1548.9, 1005.8, 1576.3)),
}


# referenced stop lines (the README's "How mapcheck reads them" table)
REFERENCED = {
    "utadl_carla_Town03.osm": 36,
    "wato_carla_Town10HD_with_regulatory.osm": 18,
    "utadl_tartu_roosi.osm": 22,
    "utadl_tartu_demo_l.osm": 39,
}


def _train(realdata: Path, name: str) -> Path:
    path = realdata / "maps" / "train" / name
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    return path


@pytest.mark.parametrize("name", sorted(TRAIN_COUNTS))
def test_train_map_counts_match_the_readme(realdata: Path, name: str, capsys: pytest.CaptureFixture[str]) -> None:
    total, lanelets = TRAIN_COUNTS[name]
    assert main(["map", "info", str(_train(realdata, name)), "--json"]) == 0
    facts = json.loads(capsys.readouterr().out)
    assert facts["stop_lines"]["total"] == total and facts["lanelets"] == lanelets
    assert not [p for p in facts["problems"] if p["severity"] == "error"]


def _stop_line_gaps_m(m: HDMap) -> list[float]:
    """Distance (m) from each stop line's midpoint to the nearest lanelet polygon."""
    polys = [Polygon(np.vstack([lt.left_m, lt.right_m[::-1]])).buffer(0) for lt in m.lanelets.values()]
    tree = shapely.STRtree(polys)
    gaps = []
    for sl in m.stop_lines.values():
        mid = Point(sl.xy_m.mean(axis=0))
        gaps.append(float(polys[int(tree.nearest(mid))].distance(mid)))
    return gaps


@pytest.mark.parametrize("name", sorted(FRAMES))
def test_maps_with_foreign_local_frames_are_placed_right(realdata: Path, name: str) -> None:
    rule, origin, bounds = FRAMES[name]
    m = load_map(_train(realdata, name))
    assert m.frame_rule == rule
    assert not [p for p in m.problems if p.code == "node.local_latlon_mismatch"]
    expected = ["map.local_coordinates_ignored"] if rule == "latlon_not_local" else []
    assert [p.code for p in m.problems] == expected
    assert m.bounds_m == pytest.approx(bounds, abs=1.0)
    assert sum(sl.referenced for sl in m.stop_lines.values()) == REFERENCED[name]
    assert max(_stop_line_gaps_m(m)) < 0.5
    # the stop lines lie where the map's lat/lon put them (as with --origin), to 1 cm
    pinned = load_map(_train(realdata, name), origin=origin)
    for sid, sl in m.stop_lines.items():
        here = m.frame.to_wgs84(sl.xy_m)
        there = pinned.frame.to_wgs84(pinned.stop_lines[sid].xy_m)
        assert np.abs(here - there).max() < 1e-7


def test_carla_town03_frame_keeps_the_lane_local_coordinates(realdata: Path) -> None:
    path = _train(realdata, "utadl_carla_Town03.osm")
    m = load_map(path)
    assert (m.frame.origin_lat, m.frame.origin_lon) == (0.0, 0.0) and len(m.intersections) == 18
    # the lane nodes' map coordinates are their local_x/local_y (metres from lat/lon 0,0)
    osm = parse_osm(path)
    coords = node_coordinates(osm, m.frame, False, [])
    local = [
        (i, float(n.tags["local_x"]), float(n.tags["local_y"])) for i, n in osm.nodes.items() if "local_x" in n.tags
    ]
    assert len(local) == 10146
    gap = np.array([np.hypot(coords[i][0] - x, coords[i][1] - y) for i, x, y in local])
    assert np.median(gap) < 1e-3 and gap.max() < 0.06
