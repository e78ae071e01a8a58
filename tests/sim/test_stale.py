"""Stale maps: the truth file matches the difference between the true and the stale map."""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import LineString, Point

from mapcheck.cli import main
from mapcheck.errors import MapError
from mapcheck.geo import MapFrame
from mapcheck.hdmap import load_map
from mapcheck.sim.osm_edit import parse_osm_tree
from mapcheck.sim.stale import make_stale_map
from mapcheck.sim.synth import simulate_world
from mapcheck.sim.world import load_world

lanelet2 = pytest.importorskip("lanelet2")


@pytest.fixture(scope="module")
def stale(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, dict]:  # type: ignore[type-arg]
    d = tmp_path_factory.mktemp("stale")
    simulate_world(d / "world", seed=21, style="grid", size_m=300.0)
    truth = make_stale_map(
        d / "world" / "map.osm", d / "old" / "stale.osm", d / "old" / "truth.json", seed=4, moved=4, deleted=3, added=2
    )
    return d / "world", d / "old" / "stale.osm", truth


def _ll(path: Path) -> object:
    m, errors = lanelet2.io.loadRobust(str(path), lanelet2.projection.UtmProjector(lanelet2.io.Origin(49.0, 8.4)))
    assert errors == []
    return m


def test_counts_and_files(stale: tuple[Path, Path, dict]) -> None:  # type: ignore[type-arg]
    world_dir, stale_path, truth = stale
    assert truth["counts"]["moved"] == 4 and truth["counts"]["deleted"] == 3 and truth["counts"]["added"] == 2
    on_disk = json.loads((stale_path.parent / "truth.json").read_text())
    assert on_disk == truth
    assert (stale_path.parent / "map_projector_info.yaml").read_text() == (
        world_dir / "map_projector_info.yaml"
    ).read_text()
    true_ids = {s.id for s in load_world(world_dir).stop_lines_truth}
    assert truth["counts"]["unchanged"] == len(true_ids) - 7
    assert set(truth["unchanged_stop_line_ids"]) <= true_ids


def test_moved_lines_differ_by_stated_offset(stale: tuple[Path, Path, dict]) -> None:  # type: ignore[type-arg]
    world_dir, stale_path, truth = stale
    hd_true, hd_old = load_map(world_dir / "map.osm"), load_map(stale_path)
    assert hd_true.frame.crs == hd_old.frame.crs
    moved = [c for c in truth["changes"] if c["change"] == "moved"]
    for c in moved:
        sid = c["stop_line_id"]
        a, b = hd_true.stop_lines[sid].xy_m, hd_old.stop_lines[sid].xy_m
        assert np.abs(a - np.array(c["true"]["xy_m"])).max() < 1e-3
        assert np.abs(b - np.array(c["stale"]["xy_m"])).max() < 1e-3
        assert 0.5 <= abs(c["offset_m"]) <= 5.0 and abs(c["angle_deg"]) <= 10.0
        h = c["heading_rad"]
        shift = (b.mean(axis=0) - a.mean(axis=0)) @ np.array([math.cos(h), math.sin(h)])
        assert shift == pytest.approx(c["offset_m"], abs=2e-3)
        da = math.degrees(math.atan2(*(b[-1] - b[0])[::-1]) - math.atan2(*(a[-1] - a[0])[::-1]))
        assert math.remainder(da - c["angle_deg"], 360.0) == pytest.approx(0.0, abs=0.01)
        assert hd_old.stop_lines[sid].referenced
        # WGS84 geometry is the same line
        frame = MapFrame.transverse_mercator(49.0, 8.4)
        assert np.abs(frame.from_wgs84(np.array(c["stale"]["lonlat"])) - b).max() < 1e-3


def test_deleted_absent_and_unreferenced(stale: tuple[Path, Path, dict]) -> None:  # type: ignore[type-arg]
    world_dir, stale_path, truth = stale
    hd_old = load_map(stale_path)
    world = load_world(world_dir)
    painted = {s.id for s in world.stop_lines_truth}
    m = _ll(stale_path)
    way_ids = {ls.id for ls in m.lineStringLayer}
    for c in (c for c in truth["changes"] if c["change"] == "deleted"):
        assert c["expected_finding"] == "new"
        assert c["stop_line_id"] not in hd_old.stop_lines and c["stop_line_id"] not in way_ids
        assert c["stop_line_id"] in painted  # the world still has the paint
        for rid in c["removed_regulatory_element_ids"]:
            assert rid not in hd_old.regulatory_elements
        for lid in c["lanelet_ids"]:
            assert not set(hd_old.lanelets[lid].regulatory_element_ids) & set(c["removed_regulatory_element_ids"])


def test_added_present_referenced_and_unpainted(stale: tuple[Path, Path, dict]) -> None:  # type: ignore[type-arg]
    world_dir, stale_path, truth = stale
    hd_old = load_map(stale_path)
    world = load_world(world_dir)
    m = _ll(stale_path)
    frame = MapFrame.transverse_mercator(49.0, 8.4)
    root = ET.parse(stale_path).getroot()
    ll_xy = {
        int(n.get("id")): frame.from_wgs84(np.array([[float(n.get("lon")), float(n.get("lat"))]]))[0]
        for n in root.iter("node")
    }
    added = [c for c in truth["changes"] if c["change"] == "added"]
    assert added
    for c in added:
        sid = c["stop_line_id"]
        assert c["expected_finding"] == "missing"
        sl = hd_old.stop_lines[sid]
        assert np.abs(sl.xy_m - np.array(c["stale"]["xy_m"])).max() < 1e-3
        assert sl.referenced and set(sl.referencing_lanelet_ids) == set(c["lanelet_ids"])
        reg = m.regulatoryElementLayer[c["regulatory_element_id"]]
        assert [ls.id for ls in reg.parameters["ref_line"]] == [sid]
        line = LineString(sl.xy_m)
        for lid in c["lanelet_ids"]:
            ll = m.laneletLayer[lid]
            assert reg.id in [r.id for r in ll.regulatoryElements]
            for p in (ll.leftBound[-1], ll.rightBound[-1]):  # at the approach lanelet's end
                assert line.distance(Point(*ll_xy[p.id])) < 0.01
        # the world has no paint there: the validator must call it missing
        for s in world.stop_lines_truth:
            assert LineString(s.xy_m).distance(line) > 2.0


def test_stale_map_is_valid_lanelet2(stale: tuple[Path, Path, dict]) -> None:  # type: ignore[type-arg]
    _, stale_path, truth = stale
    m = _ll(stale_path)
    rules = lanelet2.traffic_rules.create(
        lanelet2.traffic_rules.Locations.Germany, lanelet2.traffic_rules.Participants.Vehicle
    )
    assert list(lanelet2.routing.RoutingGraph(m, rules).checkValidity()) == []
    refs: dict[int, int] = {}
    for reg in m.regulatoryElementLayer:
        for ls in reg.parameters["ref_line"]:
            refs[ls.id] = refs.get(ls.id, 0) + 1
    stops = {ls.id for ls in m.lineStringLayer if ls.attributes["type"] == "stop_line"}
    assert set(refs) == stops and set(refs.values()) == {1}
    # no dangling node references
    root = ET.parse(stale_path).getroot()
    nodes = {n.get("id") for n in root.iter("node")}
    assert all(nd.get("ref") in nodes for nd in root.iter("nd"))
    del truth


def test_deterministic_and_cli(
    stale: tuple[Path, Path, dict],
    tmp_path: Path,  # type: ignore[type-arg]
    capsys: pytest.CaptureFixture[str],
) -> None:
    world_dir, stale_path, _ = stale
    args = [
        "simulate",
        "stale",
        str(world_dir / "map.osm"),
        "--seed",
        "4",
        "--moved",
        "4",
        "--deleted",
        "3",
        "--added",
        "2",
        "--out",
        str(tmp_path / "s.osm"),
        "--truth",
        str(tmp_path / "t.json"),
        "--json",
    ]
    assert main(args) == 0
    assert json.loads(capsys.readouterr().out)["counts"]["moved"] == 4
    assert (tmp_path / "s.osm").read_bytes() == stale_path.read_bytes()
    assert (
        main(
            [
                "simulate",
                "stale",
                str(tmp_path / "nope.osm"),
                "--seed",
                "1",
                "--out",
                str(tmp_path / "x.osm"),
                "--truth",
                str(tmp_path / "x.json"),
            ]
        )
        == 2
    )


def test_refuses_entities(tmp_path: Path) -> None:
    p = tmp_path / "evil.osm"
    p.write_text('<?xml version="1.0"?><!DOCTYPE osm [<!ENTITY a "aaaa">]><osm>&a;</osm>')
    with pytest.raises(MapError):
        parse_osm_tree(p)


def test_count_passes_separates_visits_by_time() -> None:
    from mapcheck.sim.stale import count_passes

    # A trace that goes past (0, 0), away for 60 s, and back: two passes; without times, one.
    t = np.arange(0.0, 100.0, 1.0)
    x = np.where(t < 50, t - 10.0, 90.0 - t)
    xy = np.column_stack([x, np.zeros_like(x)])
    assert count_passes(xy, t, np.array([0.0, 0.0]), 5.0) == 2
    assert count_passes(xy, None, np.array([0.0, 0.0]), 5.0) == 1
    assert count_passes(xy, t, np.array([0.0, 50.0]), 5.0) == 0
