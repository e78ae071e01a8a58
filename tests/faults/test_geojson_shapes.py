"""GeoJSON maps of odd shapes: non-object ``properties`` and absurdly deep nesting give one line, no traceback."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from mapcheck.cli import main
from mapcheck.hdmap import load_map

LINE = [[8.4, 49.0], [8.40005, 49.0]]


def _feature(props: Any, coords: Any = None, fid: int | None = None) -> dict[str, Any]:
    feat: dict[str, Any] = {"type": "Feature", "properties": props,
                            "geometry": {"type": "LineString", "coordinates": LINE if coords is None else coords}}
    if fid is not None:
        feat["id"] = fid
    return feat


def _write(path: Path, *features: dict[str, Any]) -> Path:
    path.write_text(json.dumps({"type": "FeatureCollection", "features": list(features)}))
    return path


def _one_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err
    assert err.startswith("mapcheck: error: ") and err.count("\n") == 1, err
    assert "Traceback" not in err
    return err


@pytest.mark.parametrize("props", [[1, 2], ["id", 3], "id=3", 3, 2.5, True])
def test_properties_not_an_object_is_a_map_problem(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], props: Any
) -> None:
    p = _write(tmp_path / "m.geojson", _feature({"id": 1}), _feature(props, fid=2))
    assert main(["map", "info", str(p)]) == 2
    err = _one_line(capsys)
    assert str(p) in err and "feature 1" in err and "properties" in err
    # tolerant: the good feature loads, the bad one is on the problem list
    hd = load_map(p, tolerant=True)
    assert set(hd.stop_lines) == {1}
    assert [pr.code for pr in hd.problems] == ["feature.invalid_properties"]
    assert main(["map", "info", "--tolerant", str(p)]) == 0
    assert "invalid_properties" in capsys.readouterr().out


def test_null_properties_with_a_feature_id_still_load(tmp_path: Path) -> None:
    p = _write(tmp_path / "m.geojson", _feature(None, fid=5))
    assert set(load_map(p).stop_lines) == {5}


def _deep(depth: int, open_: str = "[", close: str = "]") -> str:
    return open_ * depth + close * depth


@pytest.mark.parametrize(
    "where",
    ["coordinates", "position", "properties", "id"],
)
def test_deep_nesting_is_one_line_naming_file_and_feature(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], where: str
) -> None:
    n = 100_000
    good = json.dumps(_feature({"id": 1}))
    if where == "coordinates":
        bad = '{"type": "Feature", "properties": {"id": 2}, "geometry": {"type": "LineString", "coordinates": ' \
              + _deep(n) + "}}"
    elif where == "position":
        bad = '{"type": "Feature", "properties": {"id": 2}, "geometry": {"type": "LineString", "coordinates": ' \
              '[[8.4, 49.0, ' + _deep(n) + "], [8.40005, 49.0]]}}"
    elif where == "properties":
        bad = '{"type": "Feature", "properties": {"id": 2, "x": ' + '{"a": ' * n + "1" + "}" * n + "}, " \
              '"geometry": {"type": "LineString", "coordinates": [[8.4, 49.0], [8.40005, 49.0]]}}'
    else:
        bad = '{"type": "Feature", "properties": {"id": ' + _deep(n) + '}, ' \
              '"geometry": {"type": "LineString", "coordinates": [[8.4, 49.0], [8.40005, 49.0]]}}'
    p = tmp_path / "deep.geojson"
    p.write_text('{"type": "FeatureCollection", "features": [' + good + ", " + bad + "]}")
    assert main(["map", "info", str(p)]) == 2
    err = _one_line(capsys)
    assert str(p) in err and "nested" in err and "feature 1" in err


@pytest.mark.parametrize("depth", [50, 400, 900])
def test_moderately_deep_values_are_problems_not_crashes(tmp_path: Path, depth: int) -> None:
    """Nesting json can read is checked like any other bad value (no repr of the nested value recurses)."""
    coords = [[8.4, 49.0, json.loads(_deep(depth))], [8.40005, 49.0]]
    p = _write(tmp_path / "m.geojson", _feature({"id": 1}), _feature({"id": json.loads(_deep(depth))}),
               _feature({"id": 3}, coords=[[8.4, 49.0], [200.0, 49.0, json.loads(_deep(depth))]]),
               _feature({"id": 4}, coords=coords))
    hd = load_map(p, tolerant=True)
    assert set(hd.stop_lines) == {1, 4}
    assert sorted(pr.code for pr in hd.problems) == ["feature.invalid_geometry", "feature.invalid_id"]


def test_deeply_nested_top_level_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = tmp_path / "top.geojson"
    p.write_text('{"type": "FeatureCollection", "x": ' + _deep(100_000) + ', "features": []}')
    assert main(["map", "info", str(p)]) == 2
    err = _one_line(capsys)
    assert str(p) in err and "nested" in err
