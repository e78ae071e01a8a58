"""Worlds around real maps are painted as real streets: conventions by country, wear, one paint per line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mapcheck.errors import InputError
from mapcheck.hdmap import load_map
from mapcheck.model.build import label_lines, painted_stop_ids
from mapcheck.sim.from_map import build_world_from_map
from mapcheck.sim.real_paint import (
    PAINT_RULES,
    country_of,
    crossing_edges,
    junction_lanelets,
    paint_groups,
    ring_stripe,
    stacked,
    street_visibilities,
    touching,
    unpainted_ways,
)
from mapcheck.sim.synth import simulate_world


def _line(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y1]], dtype=np.float64)


def test_country_conventions() -> None:
    assert country_of(35.64, 139.75) == "JP"
    assert country_of(43.46, -80.54) == "NA"
    assert country_of(58.38, 26.72) == "EU" and country_of(49.0, 8.4) == "EU"
    assert country_of(0.0, 0.0) == "generic" and country_of(None, None) == "generic"
    assert PAINT_RULES["EU"].stop_width_m[0] > PAINT_RULES["NA"].stop_width_m[0]


def test_per_lane_lines_touching_end_to_end_are_one_painted_line() -> None:
    lanes = [(1, _line(0, 0, 0, 3.2)), (2, _line(0, 3.2, 0, 6.4)), (3, _line(0.05, 6.45, 0.05, 9.6))]
    groups, unpainted = paint_groups(lanes)
    assert groups == [[1, 2, 3]] and not unpainted
    assert touching(lanes[0][1], lanes[1][1])


def test_stacked_duplicate_is_painted_once() -> None:
    lines = [(10, _line(0, 0, 0, 3.5)), (11, _line(1.0, 0.2, 1.0, 3.4)), (12, _line(30, 0, 30, 3.5))]
    groups, unpainted = paint_groups(lines)
    assert sorted(map(sorted, groups)) == [[10, 11], [12]]
    assert unpainted == {11}
    assert stacked(lines[0][1], lines[1][1]) and not stacked(lines[0][1], lines[2][1])


def test_perpendicular_or_distant_lines_stay_apart() -> None:
    lines = [(1, _line(0, 0, 0, 3)), (2, _line(0, 3, 3, 3)), (3, _line(0, 3.0 + 5.0, 0, 11))]
    groups, unpainted = paint_groups(lines)
    assert len(groups) == 3 and not unpainted


def test_street_wear_is_mostly_fresh() -> None:
    v = street_visibilities(4000, np.random.default_rng(0))
    assert 0.03 < float(np.mean(v < 0.4)) < 0.07  # faded
    assert 0.75 < float(np.mean(v >= 0.7)) < 0.85  # fresh
    assert v.min() >= 0.15 and v.max() <= 1.0


@pytest.fixture(scope="module")
def town(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("town")
    simulate_world(d, seed=12, style="arterial", size_m=260.0)
    return d


def test_junction_lane_bounds_are_not_painted(town: Path) -> None:
    hd = load_map(town / "map.osm")
    inside = junction_lanelets(hd)
    assert inside, "an arterial town has junction lanelets past its stop lines"
    stop_lanelets = {lid for sl in hd.stop_line_list() for lid in sl.lanelet_ids}
    assert not inside & stop_lanelets
    blank = unpainted_ways(hd)
    world = build_world_from_map(hd, 3)
    painted = {p.map_id for p in world.paint}
    assert not blank & painted
    for w in blank:  # every blank way bounds junction lanelets only
        users = {lid for lid, lt in hd.lanelets.items() if w in (lt.left_id, lt.right_id)}
        assert users and users <= inside


def test_world_paints_stop_lines_by_the_country_rule(town: Path) -> None:
    hd = load_map(town / "map.osm")
    world = build_world_from_map(hd, 3)
    rule = PAINT_RULES[country_of(hd.frame.origin_lat, hd.frame.origin_lon)]
    widths = [p.width_m for p in world.paint if p.kind == "stop_line"]
    assert widths and all(rule.stop_width_m[0] <= w <= rule.stop_width_m[1] for w in widths)
    faint = sum(s.visibility < 0.3 for s in world.stop_lines_truth)
    assert faint <= 0.15 * len(world.stop_lines_truth) + 1


def test_dataset_labels_only_what_the_world_paints(town: Path, tmp_path: Path) -> None:
    hd = load_map(town / "map.osm")
    ids = sorted(hd.stop_lines)
    assert painted_stop_ids(tmp_path / "map.osm") is None  # no world file: every map line is labelled
    doc = {"paint": [{"kind": "stop_line", "map_id": i} for i in ids[1:]] + [{"kind": "zebra", "map_id": ids[0]}]}
    (tmp_path / "world.json").write_text(json.dumps(doc), encoding="utf-8")
    painted = painted_stop_ids(tmp_path / "map.osm")
    assert painted == set(ids[1:])
    lines, _ = label_lines(hd, painted=painted)
    assert len(lines) == len(ids) - 1
    with pytest.raises(InputError, match="paints none"):
        label_lines(hd, painted={-5})


def test_crossing_edges_pair_into_one_zebra() -> None:
    edges = [(1, _line(0, 0, 0, 10)), (2, _line(4, 0.5, 4, 9.5)), (3, _line(40, 0, 40, 8)), (4, _line(0, 20, 10, 20))]
    crossings, lone = crossing_edges(edges)
    assert len(crossings) == 1 and crossings[0].edge_ids == (1, 2)
    assert abs(crossings[0].width_m - 4.0) < 1e-9
    assert np.allclose(crossings[0].xy_m[:, 0], 2.0)  # midway between the edges, across the road
    assert lone == [3, 4]


def test_a_stripe_drawn_as_an_area_is_painted_as_one_bar() -> None:
    ring = np.array([[0, 0], [6, 0], [6, 0.45], [0, 0.45], [0, 0]], dtype=np.float64)
    stripe = ring_stripe(ring)
    assert stripe is not None
    line, width = stripe
    assert abs(width - 0.45) < 1e-9 and abs(float(np.hypot(*(line[1] - line[0]))) - 6.0) < 1e-9
    assert ring_stripe(_line(0, 0, 5, 0)) is None  # an open line is not an area
