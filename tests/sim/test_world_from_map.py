"""--from-map: a world around any Lanelet2 map (here a generated one, so the test needs no real data)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mapcheck.cli import main
from mapcheck.hdmap import load_map
from mapcheck.sim.raster import rasterize
from mapcheck.sim.scene import Material
from mapcheck.sim.synth import simulate_world
from mapcheck.sim.world import load_world


def test_from_map_reproduces_paint_and_stop_lines(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = tmp_path / "src"
    truth_world = simulate_world(src, seed=12, style="arterial", size_m=260.0)
    out = tmp_path / "fm"
    rc = main(["simulate", "world", "--from-map", str(src / "map.osm"), "--seed", "3", "--out", str(out), "--json"])
    assert rc == 0
    facts = json.loads(capsys.readouterr().out)
    assert facts["style"] == "from-map" and facts["stop_lines"] == len(truth_world.stop_lines_truth)
    world = load_world(out)
    assert (out / "map.osm").read_bytes() == (src / "map.osm").read_bytes()
    assert load_map(out / "map.osm").frame.crs == world.frame.crs == truth_world.frame.crs
    by_id = {s.id: s for s in truth_world.stop_lines_truth}
    for s in world.stop_lines_truth:
        assert np.abs(by_id[s.id].xy_m - s.xy_m).max() < 1e-3
        assert s.control == by_id[s.id].control
    faint = sum(s.visibility < 0.3 for s in world.stop_lines_truth)  # real streets' wear, not the towns' rule
    assert faint <= 0.15 * len(world.stop_lines_truth) + 1
    kinds = {p.kind for p in world.paint}
    assert {"solid", "dashed", "stop_line", "zebra"} <= kinds
    # the town's lane markings are painted (ways of type line_thin); bounds inside junctions stay blank
    src_marks = {p.map_id for p in truth_world.paint if p.kind in ("solid", "dashed")}
    assert src_marks >= {p.map_id for p in world.paint if p.kind in ("solid", "dashed")} != set()
    sc = rasterize(world, resolution_m=0.25)
    s0 = world.stop_lines_truth[0]
    r, c, inside = sc.cell_of(s0.xy_m.mean(axis=0, keepdims=True))
    assert inside[0] and sc.material[r[0], c[0]] == Material.ASPHALT and sc.paint[r[0], c[0]] > 0
    assert len(world.buildings) and len(world.trees) and len(world.parked_cars)
    assert len(world.crosswalk_paths) == len(truth_world.crosswalk_paths)


def test_from_map_missing_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", "world", "--from-map", str(tmp_path / "none.osm"), "--out", str(tmp_path / "o")]) == 2
    assert "not found" in capsys.readouterr().err
