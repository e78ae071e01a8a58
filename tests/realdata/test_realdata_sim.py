"""Simulator on real Lanelet2 maps: worlds built around them and stale versions of them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mapcheck.hdmap import load_map
from mapcheck.sim.from_map import simulate_world_from_map
from mapcheck.sim.raster import rasterize
from mapcheck.sim.scene import Material
from mapcheck.sim.stale import make_stale_map
from mapcheck.sim.world import load_world

MAPS = [
    "fzi_mapping_example.osm",
    "autoware_core_test_utils_lanelet2_map.osm",
    "autoware_core_2km_test.osm",
    "tier4_validator_stop_line__stop_line_with_traffic_sign.osm",
]


@pytest.mark.parametrize("name", MAPS)
def test_world_from_real_map(realdata: Path, tmp_path: Path, name: str) -> None:
    src = realdata / "maps" / name
    if not src.is_file():
        pytest.skip(f"{src} absent")
    world = simulate_world_from_map(src, tmp_path / "w", seed=2)
    again = load_world(tmp_path / "w")
    assert again.to_json() == world.to_json()
    hd_src = load_map(src, tolerant=True)
    hd_copy = load_map(tmp_path / "w" / "map.osm", tolerant=True)
    assert hd_copy.frame.crs == hd_src.frame.crs == world.frame.crs  # the projector file pins the reader's frame
    assert {s.id for s in world.stop_lines_truth} == set(hd_src.stop_lines)
    for s in world.stop_lines_truth:
        assert np.abs(hd_copy.stop_lines[s.id].xy_m - s.xy_m).max() < 1e-6
    assert any(p.kind in ("solid", "dashed") for p in world.paint)
    # a crop around the first lanelet is asphalt under its centerline
    lt = hd_src.lanelets[sorted(i for i, x in hd_src.lanelets.items() if x.tags.get("subtype") == "road")[0]]
    c = lt.centerline_m[len(lt.centerline_m) // 2]
    sc = rasterize(again, resolution_m=0.2, bounds_m=(c[0] - 30, c[1] - 30, c[0] + 30, c[1] + 30))
    r, col, inside = sc.cell_of(c[None, :])
    assert inside[0] and sc.material[r[0], col[0]] == Material.ASPHALT
    assert len(world.buildings) > 0


@pytest.mark.parametrize("name", MAPS[:2])
def test_stale_real_map(realdata: Path, tmp_path: Path, name: str) -> None:
    src = realdata / "maps" / name
    if not src.is_file():
        pytest.skip(f"{src} absent")
    truth = make_stale_map(src, tmp_path / "s.osm", tmp_path / "t.json", seed=1, moved=2, deleted=1, added=1)
    hd = load_map(tmp_path / "s.osm")  # strict: the stale map is a valid map
    hd_src = load_map(src, tolerant=True)
    assert hd.frame.crs == hd_src.frame.crs
    for c in truth["changes"]:
        if c["change"] == "moved":
            assert np.abs(hd.stop_lines[c["stop_line_id"]].xy_m - np.array(c["stale"]["xy_m"])).max() < 1e-3
        elif c["change"] == "deleted":
            assert c["stop_line_id"] not in hd.stop_lines
        else:
            assert hd.stop_lines[c["stop_line_id"]].referenced
    assert truth["counts"]["moved"] == 2 and truth["counts"]["deleted"] == 1 and truth["counts"]["added"] == 1
