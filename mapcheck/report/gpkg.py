"""report.gpkg: the report as a GeoPackage for QGIS (WGS84), written with geopandas / pyogrio.

Layers: ``findings`` (every finding's map line, or its observed line for new ones, with its attributes),
``observed`` (the observed lines of moved and confirmed findings), ``intersections`` (one point per intersection
at its lines' centre, with its counts), ``detections`` (every detected segment of every inference frame) and
``ego_tracks`` (one line per log). GDAL's "current date" is pinned so that the same inputs give the same bytes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mapcheck.changes.findings import Finding
from mapcheck.geo import MapFrame
from mapcheck.typing import FloatArray

FIXED_DATE = "2000-01-01T00:00:00.000Z"  # gpkg_contents.last_change: fixed, so the file is deterministic


@dataclass(frozen=True)
class GpkgExtras:
    """What the GeoPackage shows beside the findings: the detections and the ego tracks, map frame."""

    detections: Sequence[tuple[str, int, FloatArray]] = ()  # (log, stamp_ns, (2, 2) segment)
    ego_tracks: dict[str, FloatArray] = field(default_factory=dict)  # log -> (N, 2) x_m, y_m


def write_gpkg(path: Path, findings: Sequence[Finding], frame: MapFrame, extras: GpkgExtras) -> None:
    """Write ``path`` (in a staging folder: the caller swaps the folder in)."""
    import geopandas as gpd
    import pyogrio
    from shapely.geometry import LineString, Point

    pyogrio.set_gdal_config_options({"OGR_CURRENT_DATE": FIXED_DATE})

    def line(xy: FloatArray) -> LineString:
        return LineString(frame.to_wgs84(np.asarray(xy, dtype=np.float64)))

    rows, observed = [], []
    for k, f in enumerate(findings):
        geom = f.map_xy_m if f.map_xy_m is not None else f.observed_xy_m
        if geom is None:
            continue
        rows.append({"k": k, "finding": f.finding, "stop_line_id": f.stop_line_id, "intersection": f.intersection_id,
                     "confidence": round(f.confidence, 4), "offset_m": round(f.offset_m, 3),
                     "observations": f.observations, "detections": f.detections, "note": f.note,
                     "geometry": line(geom)})
        if f.observed_xy_m is not None and f.finding in ("moved", "confirmed"):
            observed.append({"k": k, "finding": f.finding, "stop_line_id": f.stop_line_id, "geometry":
                             line(f.observed_xy_m)})
    by_int: dict[str, list[Finding]] = {}
    for f in findings:
        by_int.setdefault(f.intersection_id, []).append(f)
    inters = []
    for iid in sorted(by_int):
        xy = [g for f in by_int[iid] for g in (f.map_xy_m, f.observed_xy_m) if g is not None]
        if not xy:
            continue
        c = frame.to_wgs84(np.concatenate(xy).mean(axis=0, keepdims=True))[0]
        counts = {s: sum(f.finding == s for f in by_int[iid]) for s in ("confirmed", "moved", "missing", "new",
                                                                          "unobserved")}
        inters.append({"intersection": iid, **counts, "geometry": Point(c)})
    dets = [{"log": log, "stamp_ns": int(stamp), "geometry": line(seg)} for log, stamp, seg in extras.detections]
    tracks = [{"log": log, "geometry": line(xy)} for log, xy in sorted(extras.ego_tracks.items()) if len(xy) >= 2]
    layers = {"findings": rows, "observed": observed, "intersections": inters, "detections": dets,
              "ego_tracks": tracks}
    for name, data in layers.items():
        if not data:
            continue
        gdf = gpd.GeoDataFrame(data, geometry="geometry", crs="EPSG:4326")
        gdf.to_file(path, layer=name, driver="GPKG", engine="pyogrio")
