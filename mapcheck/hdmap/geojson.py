"""GeoJSON maps: a FeatureCollection of LineStrings (WGS84, RFC 7946) with an ``id`` property per stop line."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

import numpy as np

from mapcheck.errors import GeoError, InputNotFoundError, MapError
from mapcheck.geo import MapFrame
from mapcheck.hdmap.frames import lon_centre, parse_origin
from mapcheck.hdmap.intersections import DEFAULT_MERGE_M, group_intersections
from mapcheck.hdmap.model import HDMap, MapProblem, StopLine
from mapcheck.io import write_text_atomic


def _coords(geom: Any, fid: Any) -> list[list[float]]:
    if not isinstance(geom, dict) or geom.get("type") != "LineString":
        raise ValueError(f"feature {fid}: geometry must be a LineString")
    coords = geom.get("coordinates")
    if not isinstance(coords, list) or len(coords) < 2:
        raise ValueError(f"feature {fid}: a LineString needs at least two positions")
    out = []
    for c in coords:
        if not isinstance(c, list) or len(c) < 2 or not all(isinstance(v, int | float) for v in c[:2]):
            raise ValueError(f"feature {fid}: positions must be [lon, lat]")
        if not all(math.isfinite(float(v)) for v in c[:2]) or abs(c[1]) > 90 or abs(c[0]) > 180:
            raise ValueError(f"feature {fid}: position {c[:2]} is not a valid lon/lat")
        out.append([float(c[0]), float(c[1])])
    return out


# JSON tokens that matter for nesting: a string (skipped whole; a key when a colon follows), a bracket, a comma.
_TOKEN = re.compile(r'("(?:[^"\\]|\\.)*")(\s*:)?|[\[\]{},]')


def _deepest(text: str) -> tuple[int, int, int | None]:
    """(depth, offset, index of the feature holding it or None) of the most deeply nested point of a JSON text."""
    depth = best = best_at = 0
    key = ""  # the last key of the top-level object
    feature: int | None = None  # inside the top-level "features" array: the index of the current feature
    best_feature: int | None = None
    for m in _TOKEN.finditer(text):
        tok = m.group(0)
        if m.group(1) is not None:
            if m.group(2) and depth == 1:
                key = m.group(1)
        elif tok == ",":
            if depth == 2 and feature is not None:
                feature += 1
        elif tok in "[{":
            depth += 1
            if depth == 2 and tok == "[" and key == '"features"':
                feature = 0
            if depth > best:
                best, best_at, best_feature = depth, m.start(), feature if depth > 2 else None
        else:
            if depth == 2:
                feature = None
            depth -= 1
    return best, best_at, best_feature


def _nesting_error(text: str, path: Path) -> MapError:
    """The MapError for a document json could not read for its depth, with the place of its deepest point."""
    depth, at, feature = _deepest(text)
    line = text.count("\n", 0, at) + 1
    col = at - (text.rfind("\n", 0, at) + 1) + 1
    in_feature = f" in feature {feature}" if feature is not None else ""
    return MapError(
        f"JSON nested {depth} levels deep{in_feature} (line {line}, column {col}), too deep to read",
        where=str(path),
        hint="a stop-line GeoJSON needs 6 levels (down to a position); fix the file or the tool that wrote it",
    )


def load_geojson(path: str | Path, origin: str = "", merge_m: float = DEFAULT_MERGE_M) -> HDMap:
    """Read stop lines from a GeoJSON FeatureCollection; the map frame is a transverse Mercator."""
    p = Path(path)
    if not p.is_file():
        raise InputNotFoundError(f"map file not found: {p}", hint="check the MAP path")
    try:
        text = p.read_text(encoding="utf-8-sig")  # a UTF-8 BOM is allowed
        doc = json.loads(text)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise MapError(f"not valid JSON ({exc})", where=str(p), hint="pass a GeoJSON FeatureCollection") from exc
    except RecursionError:
        raise _nesting_error(text, p) from None
    if not isinstance(doc, dict) or doc.get("type") != "FeatureCollection" or not isinstance(doc.get("features"), list):
        raise MapError("not a GeoJSON FeatureCollection", where=str(p), hint="pass a FeatureCollection of LineStrings")
    problems: list[MapProblem] = []
    raw: list[tuple[int, list[list[float]], dict[str, str]]] = []
    seen: set[int] = set()
    for k, feat in enumerate(doc["features"]):
        props = feat.get("properties") if isinstance(feat, dict) else None
        if props is not None and not isinstance(props, dict):
            problems.append(MapProblem("feature.invalid_properties", "error", "feature", k,
                                       f"properties must be an object or null, got {type(props).__name__}"))
            continue
        props = props or {}
        fid = props.get("id", feat.get("id") if isinstance(feat, dict) else None)
        try:
            if isinstance(fid, list | dict):  # never an id; and no repr of a deeply nested value
                raise TypeError("an id is a number or a string")
            sid = int(str(fid))
        except (TypeError, ValueError):
            problems.append(MapProblem("feature.invalid_id", "error", "feature", k, f"feature {k} has no integer id"))
            continue
        if sid in seen:
            problems.append(MapProblem("feature.duplicate_id", "error", "feature", sid, "duplicate stop line id"))
            continue
        try:
            coords = _coords(feat.get("geometry"), sid)
        except ValueError as exc:
            problems.append(MapProblem("feature.invalid_geometry", "error", "feature", sid, str(exc)))
            continue
        seen.add(sid)
        tags = {str(a): str(b) for a, b in props.items() if a not in ("id",) and not isinstance(b, dict | list)}
        raw.append((sid, coords, tags))
    if origin:
        lat0, lon0 = parse_origin(origin, str(p))
    elif raw:
        allc = np.array([c for _, cs, _ in raw for c in cs])
        lon0 = round(lon_centre(allc[:, 0]), 3)  # the shortest arc: right across the antimeridian too
        lat0 = round(0.5 * float(allc[:, 1].min() + allc[:, 1].max()), 3)
    else:
        lat0, lon0 = 0.0, 0.0
    frame = MapFrame.transverse_mercator(lat0, lon0)
    stop_lines: dict[int, StopLine] = {}
    for sid, coords, tags in raw:
        xy = frame.from_wgs84(np.array(coords))
        if float(np.sum(np.linalg.norm(np.diff(xy, axis=0), axis=1))) < 0.05:
            problems.append(MapProblem("stop_line.zero_length", "error", "feature", sid, "stop line has no length"))
            continue
        stop_lines[sid] = StopLine(sid, xy, tags)
    intersections, stop_lines = group_intersections(stop_lines, {}, merge_m)
    return HDMap(
        str(p),
        frame,
        stop_lines,
        {},
        {},
        intersections,
        (),
        tuple(problems),
        "geojson",
        "origin" if origin else "bbox_centre",
    )


def stop_lines_feature_collection(hdmap: HDMap) -> dict[str, Any]:
    """The map's stop lines as an RFC 7946 FeatureCollection in WGS84."""
    feats = []
    for sl in hdmap.stop_line_list():
        lonlat = hdmap.frame.to_wgs84(sl.xy_m)
        feats.append(
            {
                "type": "Feature",
                "geometry": {"type": "LineString", "coordinates": [[round(a, 9), round(b, 9)] for a, b in lonlat]},
                "properties": {
                    "id": sl.id,
                    "intersection_id": sl.intersection_id,
                    "length_m": round(sl.length_m, 3),
                    "referenced": sl.referenced,
                    "regulatory_element_ids": list(sl.regulatory_element_ids),
                    "lanelet_ids": list(sl.lanelet_ids),
                    "tags": dict(sorted(sl.tags.items())),
                },
            }
        )
    return {"type": "FeatureCollection", "features": feats}


def write_geojson(hdmap: HDMap, path: str | Path) -> None:
    """Write the stop lines as GeoJSON (WGS84), atomically."""
    if not hdmap.frame.georeferenced:
        raise GeoError(
            "the map has only local coordinates, so no WGS84 GeoJSON can be written",
            where=hdmap.source,
            hint="pass --local-crs CRS (the map frame's PROJ string or EPSG code)",
        )
    doc = stop_lines_feature_collection(hdmap)
    write_text_atomic(path, json.dumps(doc, ensure_ascii=False) + "\n")
