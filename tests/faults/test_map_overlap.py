"""Fault: a map of another place (or with a wrong origin) is noticed; map-frame errors name the map file."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mapcheck.cli import main
from mapcheck.config import Config
from mapcheck.errors import GeoError
from mapcheck.geo import SE2, SE3, MapFrame
from mapcheck.hdmap import load_map
from mapcheck.logs.types import PoseSample
from mapcheck.model.checkpoint import DEFAULT_CHECKPOINT, checkpoint_paths
from mapcheck.validate.overlap import gnss_overlap, read_gnss_fixes, track_overlap
from tests.hdmap.osm_fixtures import OsmBuilder, crossing
from tests.logs.helpers import NS, SPEED_MPS, T0_NS, write_log

needs_model = pytest.mark.skipif(not checkpoint_paths(DEFAULT_CHECKPOINT)[0].is_file(),
                                 reason="the default checkpoint is not installed")


def _map(path: Path, origin: tuple[float, float] = (49.0, 8.4)) -> Path:
    """A 4-way crossing (lanelets +-60 m, one far stop line at 500 m) georeferenced at ``origin``."""
    b = OsmBuilder(MapFrame.transverse_mercator(*origin))
    crossing(b)
    path.parent.mkdir(parents=True, exist_ok=True)
    return b.write(path)


def _far_pose(stamp_ns: int) -> PoseSample:
    t = (stamp_ns - T0_NS) / NS
    return PoseSample(stamp_ns, SE3.from_se2(SE2(5000.0 + SPEED_MPS * t, 0.0, 0.0)),
                      velocity_mps=np.array([SPEED_MPS, 0, 0]))


def _validate(tmp_path: Path, logs: list[Path], map_path: Path, *extra: str) -> int:
    return main(["validate", *map(str, logs), "--map", str(map_path), "--out", str(tmp_path / "out"),
                 "--cache", str(tmp_path / "cache"), "--quiet", *extra])


@needs_model
def test_a_map_of_another_place_is_an_input_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = write_log(tmp_path / "drive0.mcap", n=30)  # recorded at 49.0 N 8.4 E (its GNSS fixes)
    elsewhere = _map(tmp_path / "munich" / "map.osm", (48.0, 11.0))  # the same layout, 230 km away
    assert _validate(tmp_path, [log], elsewhere) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "the drive drive0.mcap does not overlap the map" in err and str(elsewhere) in err
    assert "km away" in err and "--map" in err and "origin" in err
    assert not (tmp_path / "out").exists()


@needs_model
def test_a_shifted_map_origin_is_an_input_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = write_log(tmp_path / "drive0.mcap", n=30)
    cfg = tmp_path / "c.toml"
    cfg.write_text('[map]\norigin = "49.3,8.4"\n')  # the map frame 33 km north of where the poses are
    assert _validate(tmp_path, [log], _map(tmp_path / "map.osm"), "--config", str(cfg)) == 2
    err = capsys.readouterr().err.strip()
    assert "does not overlap the map" in err and "nearest 3" in err and "km away" in err
    assert not (tmp_path / "out").exists()


@needs_model
def test_a_drive_elsewhere_is_skipped_and_reported(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    near = write_log(tmp_path / "near.mcap", n=30)
    far = write_log(tmp_path / "far.mcap", n=30, pose_fn=_far_pose)  # odometry 5 km east of the map
    assert _validate(tmp_path, [near, far], _map(tmp_path / "map.osm")) == 4
    out = capsys.readouterr().out
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    skipped = {s["log"]: s for s in summary["skipped_logs"]}
    assert set(skipped) == {"far.mcap"} and skipped["far.mcap"]["kind"] == "no_map_overlap"
    assert "does not overlap the map" in skipped["far.mcap"]["reason"]
    logs = {e["name"]: e for e in summary["inputs"]["logs"]}
    assert logs["near.mcap"]["overlap"]["fraction"] == 1.0 and logs["near.mcap"]["skipped"] is None
    assert logs["far.mcap"]["overlap"]["fraction"] == 0.0
    assert logs["far.mcap"]["overlap"]["nearest_m"] > 4000
    assert any(i.get("log") == "far.mcap" and i.get("kind") == "no_map_overlap" for i in summary["issues"])
    html = (tmp_path / "out" / "report.html").read_text()
    assert "far.mcap" in html and "does not overlap the map" in html
    assert "far.mcap: skipped" in out


def test_overlap_fraction_of_a_drive_leaving_the_map() -> None:
    bounds = (-50.0, -50.0, 50.0, 50.0)
    xy = np.column_stack([np.linspace(0.0, 400.0, 101), np.zeros(101)])  # 0 .. 400 m east
    ov = track_overlap(bounds, xy, margin_m=100.0)
    assert ov is not None and ov.points == 101
    assert ov.fraction == pytest.approx(151 / 400, abs=0.02)  # within 150 m of the origin
    assert ov.nearest_m == 0.0
    away = track_overlap(bounds, xy + [1000.0, 0.0], margin_m=100.0)
    assert away is not None and away.fraction == 0.0 and away.nearest_m == pytest.approx(950.0)
    assert track_overlap(bounds, np.zeros((0, 2)), margin_m=100.0) is None


def test_gnss_fixes_of_a_log_against_the_map(tmp_path: Path) -> None:
    log = write_log(tmp_path / "drive0.mcap", n=30)
    fixes = read_gnss_fixes([log], Config.default())
    assert fixes.shape[1] == 3 and len(fixes) >= 2
    assert np.allclose(fixes[:, 1], 49.0) and np.allclose(fixes[:, 2], 8.4, atol=1e-3)
    here = gnss_overlap(load_map(_map(tmp_path / "here.osm")), fixes, margin_m=100.0)
    there = gnss_overlap(load_map(_map(tmp_path / "there.osm", (48.0, 11.0))), fixes, margin_m=100.0)
    assert here is not None and here.fraction == 1.0
    assert there is not None and there.fraction == 0.0 and 150e3 < there.nearest_m < 300e3


def test_a_log_without_gnss_has_no_fixes(tmp_path: Path) -> None:
    log = write_log(tmp_path / "bare.mcap", n=10, extras=False)
    assert read_gnss_fixes([log], Config.default()).shape == (0, 3)
    assert read_gnss_fixes([tmp_path / "missing.mcap"], Config.default()).shape == (0, 3)


# ---- map-frame messages name the map file and the fix (item 4) ----------------------------------------------


def test_an_out_of_range_origin_names_the_map(tmp_path: Path) -> None:
    path = _map(tmp_path / "map.osm")
    with pytest.raises(GeoError) as err:
        load_map(path, origin="95,8")
    msg = str(err.value)
    assert str(path) in msg and "95" in msg and "--origin" in msg and "map.origin" in msg


def test_a_projector_origin_out_of_range_names_the_projector_file(tmp_path: Path) -> None:
    path = _map(tmp_path / "map.osm")
    projector = tmp_path / "map_projector_info.yaml"
    projector.write_text("projector_type: TransverseMercator\nmap_origin:\n  latitude: 95.0\n  longitude: 8.4\n")
    with pytest.raises(GeoError) as err:
        load_map(path)
    msg = str(err.value)
    assert str(projector) in msg and "latitude" in msg


def test_a_map_centred_beyond_85_degrees_names_the_map(tmp_path: Path) -> None:
    path = tmp_path / "polar.osm"
    path.write_text(
        '<?xml version="1.0" encoding="UTF-8"?>\n<osm version="0.6">\n'
        '  <node id="1" lat="86.0" lon="8.4"/>\n  <node id="2" lat="86.0" lon="8.4001"/>\n'
        '  <way id="3"><nd ref="1"/><nd ref="2"/><tag k="type" v="stop_line"/></way>\n</osm>\n'
    )
    with pytest.raises(GeoError) as err:
        load_map(path)
    msg = str(err.value)
    assert str(path) in msg and "--origin" in msg


@needs_model
def test_validate_with_a_local_only_map_names_the_map(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    b = OsmBuilder()
    crossing(b)
    local = b.write(tmp_path / "local.osm", latlon=False, local=True)
    assert not load_map(local).frame.georeferenced
    log = write_log(tmp_path / "drive0.mcap", n=30)
    assert _validate(tmp_path, [log], local) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert str(local) in err and "local_crs" in err
    assert not (tmp_path / "out").exists()
