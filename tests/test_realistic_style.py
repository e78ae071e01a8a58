"""The realistic town style: valid maps whose stop lines vary like real ones; the other styles unchanged."""

from __future__ import annotations

import hashlib
import importlib.util
import math
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from mapcheck.cli import main
from mapcheck.hdmap import load_map
from mapcheck.sim.realistic import line_points
from mapcheck.sim.styles import STYLES, inverse_cdf
from mapcheck.sim.synth import simulate_world
from mapcheck.sim.towns import _routable, build_network

SIZE_M = 300.0
SEEDS = (1, 3)
# sha256 of world.json for `mapcheck simulate world --seed 11 --style grid --size 300`, before the realistic style
GRID_11_300_WORLD_SHA256 = "e38c2bb99a2283c1f4846c31db07783e4b9f92ec2ea3d2297d47a9b8a6aa783c"
ROOT = Path(__file__).resolve().parents[1]


def _map_stats() -> ModuleType:
    spec = importlib.util.spec_from_file_location("map_stats", ROOT / "tools" / "map_stats.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def towns(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    out = []
    for seed in SEEDS:
        d = tmp_path_factory.mktemp(f"realistic_{seed}")
        simulate_world(d, seed=seed, style="realistic", size_m=SIZE_M)
        out.append(d)
    return out


def test_style_is_appended_and_listed(capsys: pytest.CaptureFixture[str]) -> None:
    assert STYLES[:5] == ("grid", "irregular", "arterial", "curved", "suburban") and STYLES[-1] == "realistic"
    assert main(["simulate", "world", "--help"]) == 0
    assert "realistic" in capsys.readouterr().out


def test_existing_styles_unchanged(tmp_path: Path) -> None:
    simulate_world(tmp_path, seed=11, style="grid", size_m=300.0)
    assert hashlib.sha256((tmp_path / "world.json").read_bytes()).hexdigest() == GRID_11_300_WORLD_SHA256


def test_maps_load_clean_and_truth_is_the_map(towns: list[Path]) -> None:
    from mapcheck.sim.world import load_world

    for d in towns:
        hd = load_map(d / "map.osm")  # strict: any error problem raises
        assert not hd.problems
        world = load_world(d)
        assert {s.id for s in world.stop_lines_truth} == set(hd.stop_lines)
        for s in world.stop_lines_truth:
            sl = hd.stop_lines[s.id]
            assert np.abs(sl.xy_m - s.xy_m).max() < 1e-3
            assert sl.referenced and set(sl.referencing_lanelet_ids) == set(s.lanelet_ids)
            assert set(sl.lanelet_ids) == set(s.lanelet_ids), s.id
        # one reader intersection per controlled junction
        for inter in world.intersections:
            assert len({hd.stop_lines[i].intersection_id for i in inter["stop_line_ids"]}) <= 1
        # lanes dead-end only at the world edge
        for lt in hd.lanelets.values():
            if lt.is_road and not lt.successors:
                assert np.abs(lt.centerline_m[-1]).max() > SIZE_M / 2 - 3.0, lt.id
            if lt.is_road and not lt.predecessors:
                assert np.abs(lt.centerline_m[0]).max() > SIZE_M / 2 - 3.0, lt.id


def test_lanelet2_routes_realistic_towns(towns: list[Path]) -> None:
    lanelet2 = pytest.importorskip("lanelet2")
    for d in towns:
        m, errors = lanelet2.io.loadRobust(str(d / "map.osm"), lanelet2.projection.UtmProjector(
            lanelet2.io.Origin(49.0, 8.4)))
        assert errors == []
        rules = lanelet2.traffic_rules.create(
            lanelet2.traffic_rules.Locations.Germany, lanelet2.traffic_rules.Participants.Vehicle
        )
        assert list(lanelet2.routing.RoutingGraph(m, rules).checkValidity()) == []


def test_stop_lines_span_the_real_ranges(towns: list[Path]) -> None:
    stats = _map_stats()
    rows = [r for d in towns for r in stats.line_rows(load_map(d / "map.osm"))]
    length = np.array([r["length_m"] for r in rows])
    off = np.array([r["off_perp_deg"] for r in rows])
    setback = np.array([r["setback_m"] for r in rows])
    assert length.min() < 3.25 < length.max() and length.max() > 6.0  # lane widths vary, lines across 2+ lanes
    assert (off >= 9.0).any() and off.max() <= 38.5 and (off < 1.0).mean() > 0.4  # mostly square, some skewed
    assert (setback > 1.0).any() and setback.max() <= 18.0 and (setback < 0.5).mean() > 0.5
    assert any(r["lines_per_approach"] >= 2 for r in rows)  # per-lane lines touching end to end
    assert any(r["one_way"] for r in rows) and not all(r["one_way"] for r in rows)
    assert any(r["crosswalk_m"] is not None for r in rows)


def test_generated_grid_lines_are_the_old_uniform_ones(tmp_path: Path) -> None:
    simulate_world(tmp_path, seed=2, style="grid", size_m=200.0)
    rows = _map_stats().line_rows(load_map(tmp_path / "map.osm"))
    assert rows and all(abs(r["length_m"] - 3.25) < 0.01 or r["lanes"] == 2 for r in rows)
    assert all(r["setback_m"] < 0.01 and r["off_perp_deg"] < 1.0 for r in rows)


def test_line_points_on_a_straight_approach() -> None:
    s = np.linspace(0.0, 40.0, 11)
    bounds = [np.column_stack([s, np.full_like(s, y)]) for y in (0.0, -3.5, -7.0)]  # two lanes driving +x
    pts = line_points(bounds, setback_m=10.0, skew_deg=30.0)
    assert pts is not None and pts.shape == (3, 2)
    assert np.allclose(pts[:, 1], [0.0, -3.5, -7.0])
    chord = pts[-1] - pts[0]
    assert math.degrees(math.atan2(abs(chord[0]), abs(chord[1]))) == pytest.approx(30.0, abs=1e-6)
    assert 40.0 - pts[:, 0].max() == pytest.approx(10.0, abs=1e-6)  # the leading end 10 m before the end
    assert line_points(bounds, setback_m=38.0, skew_deg=30.0) is None  # does not fit the lanelet


def test_one_way_streets_keep_the_town_routable() -> None:
    for seed in (1, 2, 3):
        net = build_network(seed, "realistic", 600.0)
        assert any(not (r.n_fwd and r.n_bwd) for r in net.roads)
        assert _routable(net)
        assert len({r.lane_w_m for r in net.roads}) > 2


def test_inverse_cdf() -> None:
    knots = ((0, 1.0), (50, 2.0), (100, 4.0))
    assert [inverse_cdf(u, knots) for u in (0.0, 0.25, 0.5, 0.75, 1.0, 2.0)] == [1.0, 1.5, 2.0, 3.0, 4.0, 4.0]
