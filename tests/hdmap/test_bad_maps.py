from __future__ import annotations

from pathlib import Path

import pytest

from mapcheck.cli import main
from mapcheck.errors import InputNotFoundError, MapError
from mapcheck.hdmap import load_map

from .osm_fixtures import OsmBuilder, crossing


def _one_line_error(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err
    assert err.startswith("mapcheck: error: ") and err.count("\n") == 1, err
    assert "Traceback" not in err
    return err


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        ("this is not xml", "not a map"),
        ('<osm><node id="1" lat="49"', "not well-formed"),
        ('<?xml version="1.0"?><osm><node id="1" lat="49" lon="8.4"/>', "not well-formed"),  # truncated
        ('<?xml version="1.0"?><svg></svg>', "not an OSM map"),
        ("", "empty"),
        (
            '<?xml version="1.0"?><!DOCTYPE lolz [<!ENTITY lol "lol"><!ENTITY lol2 "&lol;&lol;&lol;">]>'
            '<osm><node id="1" lat="&lol2;" lon="8"/></osm>',
            "entities",
        ),
    ],
)
def test_unreadable_maps_fail_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], content: str, needle: str
) -> None:
    p = tmp_path / "bad.osm"
    p.write_text(content)
    if content == "":
        p.write_bytes(b"   ")
    assert main(["map", "info", str(p)]) == 2
    err = _one_line_error(capsys)
    assert str(p) in err
    assert needle in err or (content == "" and "not a map" in err)


def test_missing_file(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["map", "info", str(tmp_path / "nope.osm")]) == 2
    assert "not found" in _one_line_error(capsys)
    with pytest.raises(InputNotFoundError):
        load_map(tmp_path / "nope.osm")


def _broken(tmp_path: Path) -> tuple[Path, dict[str, int]]:
    b = OsmBuilder()
    ids = crossing(b)
    ids["single"] = b.way([(100.0, 100.0)], type="stop_line")
    n = b.node(200.0, 200.0)
    ids["zero"] = b.way_refs([n, n], type="stop_line")
    ids["missing_nodes"] = b.way_refs([999_999, 999_998], type="stop_line")
    ids["bad_rel"] = b.relation([("way", "ref_line", 888_888)], type="regulatory_element", subtype="traffic_sign")
    nan_way = b.way([(300.0, 300.0), (303.0, 300.0)], type="stop_line")
    ids["nan"] = nan_way
    path = b.write(tmp_path / "broken.osm")
    text = path.read_text()
    # NaN coordinates on the first node of nan_way, an empty lat on another, a duplicate node id
    first = b.way_nodes(nan_way)[0]
    text = text.replace(f'<node id="{first}" lat="', f'<node id="{first}" lat="nan" old="')
    text = text.replace("</osm>", f'<node id="{first}" lat="49" lon="8.4"/>\n</osm>')
    path.write_text(text)
    return path, ids


def test_strict_mode_names_problem_and_count(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path, _ = _broken(tmp_path)
    with pytest.raises(MapError, match="problem"):
        load_map(path)
    assert main(["map", "info", str(path)]) == 2
    assert "--tolerant" in _one_line_error(capsys)


def test_tolerant_mode_lists_problems_with_ids(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path, ids = _broken(tmp_path)
    m = load_map(path, tolerant=True)
    codes = {(p.code, p.id) for p in m.problems}
    assert ("stop_line.single_node", ids["single"]) in codes
    assert ("stop_line.zero_length", ids["zero"]) in codes
    assert ("way.missing_nodes", ids["missing_nodes"]) in codes
    assert ("relation.missing_members", ids["bad_rel"]) in codes
    assert any(c == "node.duplicate_id" for c, _ in codes)
    # the valid stop lines still load
    assert all(ids[f"stop{k}"] in m.stop_lines for k in range(4))
    for bad in ("single", "zero", "missing_nodes"):
        assert ids[bad] not in m.stop_lines
    assert main(["map", "info", str(path), "--tolerant"]) == 0
    out = capsys.readouterr().out
    assert "stop_line.zero_length" in out


@pytest.mark.slow
def test_large_map_loads(tmp_path: Path) -> None:
    """A 50 MB map loads completely (its load time is benchmarks/bench_map_load.py's, not a test's)."""
    b = OsmBuilder()
    for i in range(200):  # ~50 MB: 200 x ~1600 nodes of way geometry
        for j in range(25):
            x0, y0 = i * 50.0, j * 50.0
            b.way([(x0 + k * 0.5, y0) for k in range(60)], type="line_thin", subtype="dashed")
            b.way([(x0, y0 + 1.0), (x0 + 3.0, y0 + 1.0)], type="stop_line")
    path = b.write(tmp_path / "big.osm", local=True, ele=True)
    size_mb = path.stat().st_size / 1e6
    assert size_mb > 40
    m = load_map(path)
    assert len(m.stop_lines) == 5000
