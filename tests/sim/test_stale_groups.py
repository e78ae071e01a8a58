"""Stale maps change painted lines: map lines drawn as one paint move together or go together."""

from __future__ import annotations

import gzip
import hashlib
import json
import math
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from shapely.geometry import LineString

from mapcheck.changes.findings import Finding
from mapcheck.evaluation.changes import score_findings
from mapcheck.hdmap import load_map
from mapcheck.sim.osm_edit import OsmEditor, parse_osm_tree
from mapcheck.sim.stale import MIN_CLEAR_M, line_groups, make_stale_map

DATA = Path(__file__).parent / "data"
TOWN = DATA / "town_grid_seed5_200m.osm.gz"  # simulate_world(seed=5, style="grid", size_m=200.0)
# sha256 of stale map.osm + truth.json (paths blanked, keys sorted), from the generator before it knew groups
TOWN_DIGESTS = {
    (3, None): "8bb51275d58cc51bf9aa8c8b22fccc153fa11663b8f0dbc1f48066fb584f34d0",
    (8, (4, 3, 2)): "f510d91caaca2ce3f718addd5b8282c3586a8194d9ef6a1b193f9e4c042a0aba",
}
LANE_M = 3.5


def _town(d: Path) -> Path:
    d.mkdir(parents=True, exist_ok=True)
    (d / "map.osm").write_bytes(gzip.decompress(TOWN.read_bytes()))
    shutil.copy(DATA / "town_grid_seed5_200m_projector.yaml", d / "map_projector_info.yaml")
    return d / "map.osm"


@pytest.fixture(scope="module")
def grouped(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    """The town plus three per-lane lines touching end to end (shared nodes, one element) and a stacked pair."""
    d = tmp_path_factory.mktemp("grouped")
    src = _town(d / "town")
    hd = load_map(src)
    osm = OsmEditor(parse_osm_tree(src), hd)
    x0, y0 = hd.bounds_m[2] + 60.0, hd.bounds_m[1] + 20.0
    like = osm.refs(sorted(hd.stop_lines)[0])[0]
    ends = [osm.add_node(np.array([x0 + k * LANE_M, y0]), like) for k in range(4)]
    lanes = [osm.add_way([ends[k], ends[k + 1]], {"type": "stop_line"}) for k in range(3)]
    pole = [osm.add_node(np.array([x0 - 1.5, y0 + dy]), like, 2.0) for dy in (0.0, 0.6)]
    sign = osm.add_way(pole, {"type": "traffic_sign", "subtype": "de206"})
    members = [("way", sign, "refers"), *(("way", w, "ref_line") for w in lanes)]
    reg = osm.add_relation(members, {"type": "regulatory_element", "subtype": "traffic_sign"})
    x1 = x0 + 40.0
    twins = [
        osm.add_way(
            [osm.add_node(np.array([x1, y0 + dy]), like), osm.add_node(np.array([x1 + LANE_M, y0 + dy]), like)],
            {"type": "stop_line"},
        )
        for dy in (0.0, 1.0)
    ]
    out = d / "map.osm"
    out.write_bytes(osm.to_bytes())
    shutil.copy(d / "town" / "map_projector_info.yaml", d / "map_projector_info.yaml")
    return out, {
        "lanes": lanes,
        "twins": twins,
        "reg": reg,
        "lanes_c": np.array([x0 + 1.5 * LANE_M, y0]),
        "twins_c": np.array([x1 + 0.5 * LANE_M, y0 + 0.5]),
    }


def _stale(src: Path, out: Path, seed: int, near: Any, moved: int, deleted: int) -> dict[str, Any]:
    return make_stale_map(
        src,
        out / "map.osm",
        out / "truth.json",
        seed,
        moved,
        deleted,
        0,
        near_xy_m=np.asarray(near)[None],
        near_radius_m=6.0,
    )


def test_groups_of_the_synthetic_map(grouped: tuple[Path, dict[str, Any]]) -> None:
    src, ids = grouped
    hd = load_map(src)
    groups = {g.ids: g.unpainted for g in line_groups(hd, sorted(hd.stop_lines))}
    assert groups[tuple(ids["lanes"])] == frozenset()
    assert groups[tuple(ids["twins"])] == frozenset({ids["twins"][1]})  # of a stacked pair one is painted
    assert sum(len(g) for g in groups) == len(hd.stop_lines)
    assert sum(1 for g in groups if len(g) > 1) == 2  # the town's lines are alone


@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_moving_a_group_moves_every_member_rigidly(
    grouped: tuple[Path, dict[str, Any]], tmp_path: Path, seed: int
) -> None:
    src, ids = grouped
    truth = _stale(src, tmp_path, seed, ids["lanes_c"], moved=1, deleted=0)
    moved = [c for c in truth["changes"] if c["change"] == "moved"]
    assert [c["stop_line_id"] for c in moved] == ids["lanes"] and len(truth["changes"]) == 3
    assert truth["counts"]["moved"] == 1 and truth["counts"]["deleted"] == 0
    assert all(c["group"] == ids["lanes"] and c["painted"] for c in moved)
    assert len({(c["offset_m"], c["angle_deg"], c["heading_rad"]) for c in moved}) == 1
    c0 = moved[0]
    a, h = math.radians(c0["angle_deg"]), c0["heading_rad"]
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    true = [np.array(c["true"]["xy_m"]) for c in moved]
    centre = np.mean([t.mean(axis=0) for t in true], axis=0)
    shift = c0["offset_m"] * np.array([math.cos(h), math.sin(h)])
    hd_old = load_map(tmp_path / "map.osm")
    for c, t in zip(moved, true, strict=True):
        want = (t - centre) @ rot.T + centre + shift
        assert np.abs(np.array(c["stale"]["xy_m"]) - want).max() < 1e-3
        assert np.abs(hd_old.stop_lines[c["stop_line_id"]].xy_m - want).max() < 1e-3
    # touching lines still share their end nodes
    osm = OsmEditor(parse_osm_tree(tmp_path / "map.osm"), hd_old)
    refs = [osm.refs(w) for w in ids["lanes"]]
    assert refs[0][-1] == refs[1][0] and refs[1][-1] == refs[2][0]
    assert c0["paint_offset_m"] >= MIN_CLEAR_M
    assert not set(ids["lanes"]) & set(truth["unchanged_stop_line_ids"])
    assert set(ids["twins"]) <= set(truth["unchanged_stop_line_ids"])


@pytest.mark.parametrize("seed", [1, 2, 3, 4, 5, 6])
def test_moved_twins_keep_clear_of_their_paint(grouped: tuple[Path, dict[str, Any]], tmp_path: Path, seed: int) -> None:
    src, ids = grouped
    truth = _stale(src, tmp_path, seed, ids["twins_c"], moved=1, deleted=0)
    moved = [c for c in truth["changes"] if c["change"] == "moved"]
    assert [c["stop_line_id"] for c in moved] == ids["twins"]
    assert [c["painted"] for c in moved] == [True, False]
    assert len({(c["offset_m"], c["angle_deg"]) for c in moved}) == 1
    true = [np.array(c["true"]["xy_m"]) for c in moved]
    stale = [np.array(c["stale"]["xy_m"]) for c in moved]
    for i in (0, 1):  # rigid: the twins keep their spacing
        assert np.linalg.norm(stale[1][i] - stale[0][i]) == pytest.approx(
            np.linalg.norm(true[1][i] - true[0][i]), abs=1e-3
        )
    paint = LineString(true[0])
    clear = min(paint.distance(LineString(s).interpolate(0.5, normalized=True)) for s in stale)
    assert clear >= MIN_CLEAR_M  # neither stale twin lies on the paint (validate would see it "here")
    assert moved[0]["paint_offset_m"] == pytest.approx(clear, abs=1e-4)


def test_deleting_a_group_removes_every_member(grouped: tuple[Path, dict[str, Any]], tmp_path: Path) -> None:
    src, ids = grouped
    truth = _stale(src, tmp_path, 1, ids["lanes_c"], moved=0, deleted=1)
    deleted = [c for c in truth["changes"] if c["change"] == "deleted"]
    assert [c["stop_line_id"] for c in deleted] == ids["lanes"]
    assert all(c["group"] == ids["lanes"] and c["expected_finding"] == "new" for c in deleted)
    assert truth["counts"]["deleted"] == 1
    assert [r for c in deleted for r in c["removed_regulatory_element_ids"]] == [ids["reg"]]
    hd_old = load_map(tmp_path / "map.osm")
    assert not set(ids["lanes"]) & set(hd_old.stop_lines) and ids["reg"] not in hd_old.regulatory_elements
    assert set(ids["twins"]) <= set(hd_old.stop_lines)


@pytest.mark.parametrize(("seed", "counts"), sorted(TOWN_DIGESTS, key=str))
def test_town_stale_maps_unchanged(tmp_path: Path, seed: int, counts: tuple[int, int, int] | None) -> None:
    src = _town(tmp_path / "town")
    moved, deleted, added = counts or (None, None, None)
    make_stale_map(src, tmp_path / "s" / "map.osm", tmp_path / "s" / "truth.json", seed, moved, deleted, added)
    doc = json.loads((tmp_path / "s" / "truth.json").read_text())
    doc["source_map"] = doc["stale_map"] = ""
    blob = (tmp_path / "s" / "map.osm").read_bytes() + json.dumps(doc, sort_keys=True).encode()
    assert hashlib.sha256(blob).hexdigest() == TOWN_DIGESTS[(seed, counts)]


def _finding(kind: str, sid: int | None, xy: Any) -> Finding:
    arr = np.asarray(xy, dtype=np.float64)
    return Finding(kind, sid, "i", 1.0, 5, 5, arr if sid is not None else None, arr)


def _entry(kind: str, sid: int, xy: list[list[float]], group: list[int], painted: bool) -> dict[str, Any]:
    expected = {"moved": "moved", "deleted": "new"}[kind]
    ch = {"change": kind, "expected_finding": expected, "stop_line_id": sid, "true": {"xy_m": xy}}
    ch.update(group=group, painted=painted, offset_m=2.0, paint_offset_m=2.0)
    return ch


def test_score_counts_a_group_once() -> None:
    twin_a, twin_b = [[0.0, 0.0], [3.5, 0.0]], [[0.0, 1.0], [3.5, 1.0]]
    lanes = [[[20.0 + 3.5 * k, 0.0], [23.5 + 3.5 * k, 0.0]] for k in range(3)]
    truth = {
        "changes": [
            _entry("moved", 1, twin_a, [1, 2], True),
            _entry("moved", 2, twin_b, [1, 2], False),
            *(_entry("deleted", 10 + k, xy, [10, 11, 12], True) for k, xy in enumerate(lanes)),
        ],
        "unchanged_stop_line_ids": [50],
    }
    on_paint = [[0.0, 0.1], [3.5, 0.1]]  # validate puts both twins onto the one paint
    findings = [
        _finding("moved", 1, on_paint),
        _finding("moved", 2, on_paint),
        _finding("new", None, [[20.0, 0.2], [30.5, 0.2]]),  # one new line across the three lanes
        _finding("confirmed", 50, [[100.0, 0.0], [103.0, 0.0]]),
    ]
    s = score_findings(findings, truth)
    assert (s["changes"], s["found"], s["map_line_changes"], s["observed_changes"]) == (2, 2, 5, 2)
    assert s["false_new"] == 0 and s["false_flags"] == 0 and s["unchanged_observed"] == 1
    errs = [r["offset_error_m"] for r in s["rows"] if "offset_error_m" in r]
    assert errs == [0.1, 0.1]  # the unpainted twin's error is to the paint, not to its own old place
    assert [r["finding"] for r in s["rows"][2:]] == ["new (group)", "new", "new (group)"]
    # a group is moved only when every member is
    s2 = score_findings([*findings[:1], _finding("confirmed", 2, twin_b), *findings[2:]], truth)
    assert (s2["changes"], s2["found"]) == (2, 1)
    # no new line: the deleted group is one change not found
    s3 = score_findings(findings[:2], truth)
    assert (s3["found"], s3["false_new"]) == (1, 0)
    assert [r["found"] for r in s3["change_rows"]] == [True, False]
