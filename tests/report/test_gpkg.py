"""report.gpkg: the findings, observed lines, intersections, detections and ego tracks, in WGS84, deterministic."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mapcheck.changes.findings import Finding
from mapcheck.geo import MapFrame
from mapcheck.report.gpkg import GpkgExtras, write_gpkg


def _inputs() -> tuple[list[Finding], MapFrame, GpkgExtras]:
    xy = np.array([[100.0, 50.0], [100.0, 53.5]])
    moved = Finding(finding="moved", stop_line_id=7, intersection_id="int-7", confidence=0.99, observations=9,
                    detections=9, map_xy_m=xy, observed_xy_m=xy + [1.2, 0.0])
    new = Finding(finding="new", stop_line_id=None, intersection_id="int-7", confidence=0.97, observations=6,
                  detections=5, map_xy_m=None, observed_xy_m=np.array([[90.0, 40.0], [93.0, 40.0]]))
    extras = GpkgExtras([("a.mcap", 5, xy + [1.1, 0.05])], {"a.mcap": np.array([[0.0, 0.0], [50.0, 1.0], [99.0, 2.0]])})
    return [moved, new], MapFrame.transverse_mercator(49.0, 8.4), extras


def test_layers_hold_the_report_in_wgs84(tmp_path: Path) -> None:
    import geopandas as gpd
    import pyogrio

    findings, frame, extras = _inputs()
    write_gpkg(tmp_path / "report.gpkg", findings, frame, extras)
    layers = {name for name, _ in pyogrio.list_layers(tmp_path / "report.gpkg")}
    assert layers == {"findings", "observed", "intersections", "detections", "ego_tracks"}
    f = gpd.read_file(tmp_path / "report.gpkg", layer="findings")
    assert list(f.finding) == ["moved", "new"] and f.crs.to_epsg() == 4326
    lon, lat = f.geometry.iloc[0].coords[0]
    assert abs(lon - 8.4) < 0.01 and abs(lat - 49.0) < 0.01
    inter = gpd.read_file(tmp_path / "report.gpkg", layer="intersections")
    assert list(inter["intersection"]) == ["int-7"]
    assert int(inter["moved"].iloc[0]) == 1 and int(inter["new"].iloc[0]) == 1
    assert len(gpd.read_file(tmp_path / "report.gpkg", layer="ego_tracks").geometry.iloc[0].coords) == 3


def test_same_inputs_give_the_same_bytes(tmp_path: Path) -> None:
    findings, frame, extras = _inputs()
    write_gpkg(tmp_path / "a.gpkg", findings, frame, extras)
    write_gpkg(tmp_path / "b.gpkg", findings, frame, extras)
    assert (tmp_path / "a.gpkg").read_bytes() == (tmp_path / "b.gpkg").read_bytes()
