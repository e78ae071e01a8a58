"""[map] intersection_merge_m sets how far apart the stop lines of one junction may be."""

from __future__ import annotations

from pathlib import Path

from mapcheck.config import Config
from mapcheck.hdmap import load_map, write_geojson
from mapcheck.sim.synth import simulate_world


def test_intersection_merge_distance_comes_from_the_config(tmp_path: Path) -> None:
    simulate_world(tmp_path / "w", 3, "grid", 300.0, (49.0, 8.4))
    path = tmp_path / "lines.geojson"  # no lanelets: stop lines group by distance alone
    write_geojson(load_map(tmp_path / "w" / "map.osm"), path)
    default = load_map(path)
    tight = load_map(path, Config.default().merged({"map": {"intersection_merge_m": 1.0}}))
    assert set(default.stop_lines) == set(tight.stop_lines)
    assert len(tight.intersections) > len(default.intersections)
    assert sum(len(i.stop_line_ids) for i in tight.intersections.values()) == len(tight.stop_lines)
