"""Findings as RFC 7946 GeoJSON in WGS84 (lon, lat)."""

from __future__ import annotations

import datetime as dt
from collections.abc import Sequence
from typing import Any

from mapcheck.changes.findings import Finding
from mapcheck.geo import MapFrame
from mapcheck.typing import FloatArray


def _lonlat(frame: MapFrame, xy: FloatArray) -> list[list[float]]:
    return [[round(float(a), 9), round(float(b), 9)] for a, b in frame.to_wgs84(xy)]


def iso_time(stamp_ns: int | None) -> str | None:
    """Log time as ISO 8601 UTC (None stays None)."""
    if stamp_ns is None:
        return None
    t = dt.datetime.fromtimestamp(stamp_ns / 1e9, tz=dt.UTC)
    return t.isoformat(timespec="milliseconds").replace("+00:00", "Z")


def finding_properties(f: Finding) -> dict[str, Any]:
    """The report schema's properties of one finding."""
    return {
        "finding": f.finding,
        "stop_line_id": f.stop_line_id,
        "intersection_id": f.intersection_id,
        "offset_m": round(f.offset_m, 3),
        "offset_xy_m": [round(f.offset_xy_m[0], 3), round(f.offset_xy_m[1], 3)],
        "angle_deg": round(f.angle_deg, 2),
        "observations": f.observations,
        "detections": f.detections,
        "match_rate": round(f.match_rate, 4),
        "confidence": round(f.confidence, 4),
        "logs": list(f.logs),
        "first_seen": iso_time(f.first_seen_ns),
        "last_seen": iso_time(f.last_seen_ns),
        "first_appeared": f.first_appeared,
        "note": f.note,
    }


def finding_feature(f: Finding, frame: MapFrame, finding_id: str | None = None, review: str | None = None
                    ) -> dict[str, Any]:
    """One Feature: a moved line is a MultiLineString [where it now is, where the map has it].

    With ``finding_id`` (the history key reviews name) the properties carry it and the ``review`` (or null).
    """
    props = finding_properties(f)
    if finding_id is not None:
        props["finding_id"] = finding_id
        props["review"] = review
    if f.finding == "moved" and f.observed_xy_m is not None and f.map_xy_m is not None:
        geom: dict[str, Any] = {
            "type": "MultiLineString",
            "coordinates": [_lonlat(frame, f.observed_xy_m), _lonlat(frame, f.map_xy_m)],
        }
        props["geometry_roles"] = ["observed", "map"]
    else:
        xy = f.observed_xy_m if f.finding == "new" else f.map_xy_m
        assert xy is not None
        geom = {"type": "LineString", "coordinates": _lonlat(frame, xy)}
        props["geometry_roles"] = ["observed" if f.finding == "new" else "map"]
    return {"type": "Feature", "geometry": geom, "properties": props}


def _ided(findings: Sequence[Finding], ids: Sequence[str] | None, reviews: Sequence[str | None] | None
          ) -> list[tuple[Finding, str | None, str | None]]:
    n = len(findings)
    return list(zip(findings, ids if ids is not None else [None] * n, reviews if reviews is not None else [None] * n,
                    strict=True))


def changes_feature_collection(findings: Sequence[Finding], frame: MapFrame, ids: Sequence[str] | None = None,
                               reviews: Sequence[str | None] | None = None) -> dict[str, Any]:
    """All findings, one Feature each (with ``ids``: each one's finding id and review)."""
    feats = [finding_feature(f, frame, i, r) for f, i, r in _ided(findings, ids, reviews)]
    return {"type": "FeatureCollection", "features": feats}


def intersection_feature_collections(findings: Sequence[Finding], frame: MapFrame, ids: Sequence[str] | None = None,
                                     reviews: Sequence[str | None] | None = None) -> dict[str, dict[str, Any]]:
    """Per intersection id: its findings, plus separate map/observed LineStrings for moved lines."""
    out: dict[str, dict[str, Any]] = {}
    for f, i, r in _ided(findings, ids, reviews):
        fc = out.setdefault(f.intersection_id, {"type": "FeatureCollection", "features": []})
        fc["features"].append(finding_feature(f, frame, i, r))
    return dict(sorted(out.items()))
