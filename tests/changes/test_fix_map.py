from __future__ import annotations

from pathlib import Path

import numpy as np

from mapcheck.changes import EvidenceAccumulator, decide
from mapcheck.grid.spec import GridSpec
from mapcheck.hdmap import load_map
from mapcheck.report.fixed_map import write_fixed_map

from ..hdmap.osm_fixtures import OsmBuilder, crossing
from .test_decide import _frames


def test_fixed_map_applies_moved_missing_new(tmp_path: Path) -> None:
    b = OsmBuilder()
    ids = crossing(b)
    src = b.write(tmp_path / "m.osm")
    hd = load_map(src, origin="49.0,8.4")
    lines = {k: hd.stop_lines[ids[f"stop{k}"]].xy_m for k in range(4)}
    moved = lines[1] + np.array([0.0, -2.0])
    new_line = np.array([[-30.0, -3.5], [-30.0, 0.0]])
    acc = EvidenceAccumulator(hd, GridSpec())
    acc.add_frames(_frames([lines[0], moved, lines[3], new_line], seed=1))
    findings = decide(acc)
    out = tmp_path / "fixed.osm"
    assert write_fixed_map(src, findings, out, hd) == 3
    fixed = load_map(out, origin="49.0,8.4")
    assert ids["stop2"] not in fixed.stop_lines
    assert np.abs(fixed.stop_lines[ids["stop1"]].xy_m - moved).max() < 0.2
    assert fixed.stop_lines[ids["stop1"]].tags["mapcheck:finding"] == "moved"
    added = [s for s in fixed.stop_lines.values() if s.tags.get("mapcheck:finding") == "new"]
    assert len(added) == 1 and np.abs(added[0].xy_m.mean(axis=0) - new_line.mean(axis=0)).max() < 0.3
    # lanelets untouched: the moved line got new nodes
    assert len(fixed.lanelets) == len(hd.lanelets)
    for lid, lt in hd.lanelets.items():
        assert np.allclose(fixed.lanelets[lid].left_m, lt.left_m, atol=1e-6)
