"""Rule 3 of the frame choice when local_x/local_y are not MGRS: a UTM offset frame, lat/lon, or a refusal."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from mapcheck.cli import main
from mapcheck.errors import InputError
from mapcheck.geo import MapFrame, utm_offset_frame
from mapcheck.hdmap import load_map
from mapcheck.sim.osm_writer import projector_yaml
from tests.hdmap.osm_fixtures import OsmBuilder


def _approach(b: OsmBuilder) -> tuple[int, list[int]]:
    """A 60 m lanelet ending at x=0 and a stop line with its own nodes across its end; (stop id, its nodes)."""
    lb = b.way([(-60.0, 0.0), (-30.0, 0.0), (0.0, 0.0)], type="line_thin")
    rb = b.way([(-60.0, -3.5), (-30.0, -3.5), (0.0, -3.5)], type="line_thin")
    b.lanelet(lb, rb)
    stop = b.way([(0.0, 0.0), (0.0, -3.5)], type="stop_line")
    return stop, b.way_nodes(stop)


def _drop_local(path: Path, node_ids: list[int], keep_latlon: bool = True) -> None:
    """Remove local_x/local_y from some nodes (or their lat/lon instead)."""
    tree = ET.parse(path)
    for node in tree.getroot().iter("node"):
        if int(node.get("id", "0")) not in node_ids:
            continue
        if keep_latlon:
            for tag in [t for t in node.findall("tag") if t.get("k") in ("local_x", "local_y")]:
                node.remove(tag)
        else:
            node.set("lat", "")
            node.set("lon", "")
    tree.write(path, encoding="utf-8", xml_declaration=True)


@pytest.mark.parametrize("origin", [(0.0, 0.0), (49.0, 8.4)])
def test_utm_offsets_with_latlon_only_stop_line_nodes(tmp_path: Path, origin: tuple[float, float]) -> None:
    frame = utm_offset_frame(*origin)  # local_x/local_y = UTM minus the origin's UTM (CARLA maps: 0,0)
    b = OsmBuilder(frame)
    stop, stop_nodes = _approach(b)
    path = b.write(tmp_path / "m.osm", latlon=True, local=True)
    _drop_local(path, stop_nodes)  # like the CARLA Town03 map: stop-line nodes carry lat/lon only
    m = load_map(path)
    assert m.frame_rule == "utm_origin" and m.frame.kind == "utm_offset"
    assert (m.frame.origin_lat, m.frame.origin_lon) == pytest.approx(origin, abs=1e-8)
    assert not m.problems
    assert m.stop_lines[stop].xy_m == pytest.approx(np.array([[0.0, 0.0], [0.0, -3.5]]), abs=2e-3)
    assert m.lanelets[next(iter(m.lanelets))].left_m[0] == pytest.approx([-60.0, 0.0], abs=2e-3)
    assert m.stop_lines[stop].lanelet_ids == tuple(m.lanelets)
    # the simulator's projector file for this frame reads back as the same frame
    (tmp_path / "map_projector_info.yaml").write_text(projector_yaml(m.frame))
    again = load_map(path)
    assert again.frame_rule == "projector_file" and again.frame.crs == m.frame.crs


def _rotated_local(b: OsmBuilder, path: Path) -> None:
    """Rewrite local_x/local_y as another projection: rotated 2.3 degrees and shifted by 9.4 / 10.1 km."""
    tree = ET.parse(path)
    c, s = np.cos(np.radians(2.3)), np.sin(np.radians(2.3))
    xy = {i: (x, y) for i, x, y, _ in b.nodes}
    for node in tree.getroot().iter("node"):
        x, y = xy[int(node.get("id", "0"))]
        for tag in node.findall("tag"):
            if tag.get("k") == "local_x":
                tag.set("v", f"{c * x - s * y + 9400.0:.4f}")
            elif tag.get("k") == "local_y":
                tag.set("v", f"{s * x + c * y + 10100.0:.4f}")
    tree.write(path, encoding="utf-8", xml_declaration=True)


def test_other_projection_in_local_tags_reads_latlon(tmp_path: Path) -> None:
    b = OsmBuilder(MapFrame.transverse_mercator(58.386, 26.729))
    stop, _ = _approach(b)
    path = b.write(tmp_path / "m.osm", latlon=True, local=True)
    _rotated_local(b, path)
    m = load_map(path)
    assert m.frame_rule == "latlon_not_local" and m.frame.kind == "tmerc"
    assert [p.code for p in m.problems] == ["map.local_coordinates_ignored"]
    pinned = load_map(path, origin="58.386,26.729")
    assert m.frame.to_wgs84(m.stop_lines[stop].xy_m) == pytest.approx(
        pinned.frame.to_wgs84(pinned.stop_lines[stop].xy_m), abs=1e-9
    )
    assert m.stop_lines[stop].length_m == pytest.approx(3.5, abs=1e-3)


def test_other_projection_with_local_only_nodes_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    b = OsmBuilder(MapFrame.transverse_mercator(58.386, 26.729))
    _, stop_nodes = _approach(b)
    path = b.write(tmp_path / "m.osm", latlon=True, local=True)
    _rotated_local(b, path)
    _drop_local(path, stop_nodes[:1], keep_latlon=False)
    with pytest.raises(InputError, match="no map frame fits both"):
        load_map(path)
    assert main(["map", "info", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--origin LAT,LON" in err and str(path) in err


def test_mgrs_local_kept_when_latlon_are_all_zero_or_agree(tmp_path: Path) -> None:
    b = OsmBuilder(MapFrame.mgrs("54SVE"))
    stop = b.way([(3700.0, 73700.0), (3703.0, 73700.0)], type="stop_line")
    b.way([(3690.0, 73710.0), (3720.0, 73712.0)], type="line_thin")
    path = b.write(tmp_path / "m.osm", latlon=True, local=True)
    assert load_map(path).frame_rule == "mgrs_local"
    zero = tmp_path / "zero.osm"  # lat/lon all 0 (Vector Map Builder output): they cannot tell the frame
    tree = ET.parse(path)
    for node in tree.getroot().iter("node"):
        node.set("lat", "0.0")
        node.set("lon", "0.0")
    tree.write(zero, encoding="utf-8", xml_declaration=True)
    m = load_map(zero)
    assert m.frame_rule == "mgrs_local" and m.frame.mgrs_code == "31NAA"
    assert m.stop_lines[stop].xy_m[0] == pytest.approx([3700.0, 73700.0])
