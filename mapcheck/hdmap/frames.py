"""Choosing the map frame of a Lanelet2 map and computing node coordinates in it.

Rule, first match wins (documented in docs/formats.md):
1. ``--origin LAT,LON`` / config ``map.origin``: transverse Mercator at that origin, from lat/lon.
2. ``map_projector_info.yaml`` beside the map (Autoware): MGRS, TransverseMercator, LocalCartesianUTM or Local.
3. Nodes carry ``local_x``/``local_y`` and a valid ``mgrs_code`` (or lat/lon that fix the MGRS square): the
   Autoware MGRS frame, with local coordinates used as they are and checked against lat/lon (0.05 m), unless
   the lat/lon show that local_x/local_y are another frame (median disagreement over 1 m):
   a. a constant offset: UTM minus the UTM of an origin (Autoware's LocalCartesianUTM; CARLA maps use lat/lon
      0,0), read from lat/lon as that projector reads it;
   b. otherwise local_x/local_y are an unknown projection: lat/lon as in rule 4, with a warning; where some
      nodes have only local coordinates no frame fits both and the map is refused (``--origin`` fixes it).
4. Nodes carry lat/lon: transverse Mercator at the centre of their lat/lon bounding box, rounded to 1e-3 deg
   (the longitude box is the shortest arc, so a map across the antimeridian is centred on it).
5. Nodes carry only local coordinates: a local frame, georeferenced only with ``--local-crs``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from mapcheck.errors import GeoError, MapError
from mapcheck.geo import MapFrame, mgrs_square_of, utm_offset_frame
from mapcheck.hdmap.model import MapProblem
from mapcheck.hdmap.osm import OsmData, OsmNode
from mapcheck.typing import FloatArray

PROJECTOR_FILE = "map_projector_info.yaml"
LOCAL_AGREEMENT_M = 0.05
MGRS_AGREEMENT_M = 1.0  # median local_x/local_y vs MGRS(lat/lon) disagreement up to which they are MGRS


def lon_centre(lons: Any) -> float:
    """The centre longitude (deg) of the shortest arc holding all ``lons``: across the antimeridian it is near 180.

    The plain bounding-box centre of 179.99 and -179.99 is 0, on the other side of the earth.
    """
    v = np.sort(np.mod(np.asarray(lons, dtype=np.float64).ravel() + 180.0, 360.0) - 180.0)
    if v.size == 0:
        return 0.0
    gaps = np.diff(np.append(v, v[0] + 360.0))  # the gap after each longitude; the last one wraps around
    k = int(np.argmax(gaps))
    if k == v.size - 1:  # the widest gap is the one across the antimeridian: the plain centre
        return float(0.5 * (v[0] + v[-1]))
    c = 0.5 * (v[k + 1] + v[k] + 360.0)
    return float(c - 360.0 if c > 180.0 else c)


ORIGIN_HINT = "pass --origin LAT,LON (or set map.origin in the config) in degrees, latitude first, e.g. 49.0,8.4"


def parse_origin(text: str, where: str | None = None) -> tuple[float, float]:
    """'LAT,LON' -> (lat, lon) in degrees; ``where`` (the map file) goes into the error."""
    try:
        lat_s, lon_s = text.split(",")
        lat, lon = float(lat_s), float(lon_s)
    except ValueError as exc:
        raise GeoError(f"invalid origin {text!r} (expected LAT,LON)", where=where, hint=ORIGIN_HINT) from exc
    if not (math.isfinite(lat) and math.isfinite(lon) and abs(lat) <= 85 and abs(lon) <= 180):
        raise GeoError(
            f"origin {text!r} is out of range (latitude {lat:g} must be within -85..85, longitude {lon:g} "
            "within -180..180)",
            where=where,
            hint=ORIGIN_HINT,
        )
    return lat, lon


def local_only_error(map_path: str | Path) -> GeoError:
    """The error for a map with only local coordinates where WGS84 output is needed (e.g. a validate report)."""
    return GeoError(
        "the map has only local coordinates (no lat/lon, no map_projector_info.yaml), so no WGS84 output "
        "(changes.geojson) can be made",
        where=str(map_path),
        hint="set map.local_crs in the --config TOML (or pass --local-crs where the command has it) to the map "
        f"frame's PROJ string or EPSG code, or put a {PROJECTOR_FILE} beside the map",
    )


def read_projector_info(map_path: Path) -> dict[str, Any] | None:
    """The Autoware projector file beside the map, or None."""
    p = map_path.parent / PROJECTOR_FILE
    if not p.is_file():
        return None
    from ruamel.yaml import YAML
    from ruamel.yaml.error import YAMLError

    try:
        data = YAML(typ="safe", pure=True).load(p.read_text(encoding="utf-8"))
    except (YAMLError, UnicodeDecodeError) as exc:
        raise MapError(f"unreadable projector file ({exc})", where=str(p), hint="fix or remove it") from exc
    if not isinstance(data, dict) or "projector_type" not in data:
        raise MapError("projector file lacks projector_type", where=str(p), hint="fix or remove it")
    return data


def _float(s: str | None) -> float | None:
    if s is None or s.strip() == "":
        return None
    try:
        v = float(s)
    except ValueError:
        return None
    return v


def _num(s: str | None) -> float:
    """``_float`` with NaN for no value (a value that is NaN stays NaN: both count as invalid coordinates)."""
    if s is None:
        return math.nan
    try:
        return float(s)
    except ValueError:
        return math.nan


def _frame_from_projector(info: dict[str, Any], where: str, local_crs: str | None) -> tuple[MapFrame, bool]:
    kind = str(info.get("projector_type"))
    origin = info.get("map_origin") or {}
    if kind == "MGRS":
        grid = info.get("mgrs_grid")
        if not grid:
            raise MapError("MGRS projector file lacks mgrs_grid", where=where)
        try:
            return MapFrame.mgrs(str(grid)[:5]), True
        except GeoError as exc:
            raise GeoError(f"MGRS projector file: {exc.what}", where=where,
                           hint="fix mgrs_grid (a 100 km square such as 54SUE)") from exc
    if kind in ("TransverseMercator", "LocalCartesianUTM", "LocalCartesian"):
        try:
            lat, lon = float(origin["latitude"]), float(origin["longitude"])
        except (KeyError, TypeError, ValueError) as exc:
            raise MapError(f"{kind} projector file lacks map_origin latitude/longitude", where=where) from exc
        try:
            if kind == "LocalCartesianUTM":
                return utm_offset_frame(lat, lon), False
            return MapFrame.transverse_mercator(lat, lon), False
        except GeoError as exc:
            raise GeoError(
                f"{kind} projector file has map_origin latitude {lat:g}, longitude {lon:g}: out of range "
                "(latitude within -85..85, longitude within -180..180)",
                where=where,
                hint="fix map_origin in the projector file, or pass --origin LAT,LON",
            ) from exc
    if kind == "Local":
        return MapFrame.local(local_crs), True
    raise MapError(f"unknown projector_type {kind!r}", where=where, hint="use MGRS, TransverseMercator, Local")


def _bbox_frame(has_latlon: list[OsmNode], map_path: Path) -> MapFrame:
    """Rule 4: transverse Mercator at the centre of the nodes' lat/lon box, rounded to 0.001 degree."""
    lats = np.array([float(n.lat) for n in has_latlon])
    lons = np.array([float(n.lon) for n in has_latlon])
    lat0 = round(0.5 * (lats.min() + lats.max()), 3)
    lon0 = round(lon_centre(lons), 3)
    try:
        return MapFrame.transverse_mercator(lat0, lon0)
    except GeoError as exc:
        raise GeoError(
            f"the map's nodes centre on latitude {lat0:g}, longitude {lon0:g}, outside the -85..85 latitude "
            "a transverse Mercator map frame is made for",
            where=str(map_path),
            hint="fix the nodes' lat/lon, or " + ORIGIN_HINT,
        ) from exc


def _paired(has_local: list[OsmNode]) -> tuple[FloatArray, FloatArray]:
    """(N, 2) lon/lat and (N, 2) local_x/local_y of the nodes that carry valid values of both."""
    rows = []
    for n in has_local:
        a, b = _float(n.lat), _float(n.lon)
        x, y = _float(n.tags.get("local_x")), _float(n.tags.get("local_y"))
        if a is not None and b is not None and x is not None and y is not None and abs(a) <= 90 and abs(b) <= 180:
            rows.append((b, a, x, y))
    arr = np.array(rows, dtype=np.float64).reshape(-1, 4)
    ok = np.isfinite(arr).all(axis=1)
    return arr[ok, :2], arr[ok, 2:]


def _utm_origin_frame(mgrs: MapFrame, lonlat: FloatArray, local: FloatArray) -> MapFrame | None:
    """The LocalCartesianUTM frame in which local_x/local_y agree with lat/lon (a constant offset), or None."""
    shift = np.median(local - mgrs.from_wgs84(lonlat), axis=0)
    lon_o, lat_o = mgrs.to_wgs84(-shift.reshape(1, 2))[0]  # where local_x/local_y would be 0, 0
    if not (math.isfinite(lat_o) and math.isfinite(lon_o) and abs(lat_o) < 84.0):
        return None
    lat0, lon0 = round(float(lat_o), 8) + 0.0, round(float((lon_o + 180.0) % 360.0 - 180.0), 8) + 0.0  # no -0.0
    frame = utm_offset_frame(lat0, lon0)
    err = np.hypot(*(local - frame.from_wgs84(lonlat)).T)
    return frame if float(np.median(err)) <= LOCAL_AGREEMENT_M else None


def _local_frame(
    square: str,
    has_latlon: list[OsmNode],
    has_local: list[OsmNode],
    map_path: Path,
    problems: list[MapProblem] | None,
) -> tuple[MapFrame, bool, str]:
    """Rule 3: the MGRS frame, unless the lat/lon show that local_x/local_y are another frame (3a, 3b)."""
    mgrs = MapFrame.mgrs(square)
    lonlat, local = _paired(has_local)
    if len(lonlat) < 3 or float(np.ptp(lonlat, axis=0).max()) < 1e-9:  # no lat/lon that can tell: as Autoware
        return mgrs, True, "mgrs_local"
    median_m = float(np.median(np.hypot(*(local - mgrs.from_wgs84(lonlat)).T)))
    if median_m <= MGRS_AGREEMENT_M:
        return mgrs, True, "mgrs_local"
    local_only = sum(
        1
        for n in has_local
        if (_float(n.lat) is None or _float(n.lon) is None)
        and _float(n.tags.get("local_x")) is not None
        and _float(n.tags.get("local_y")) is not None
    )
    utm = _utm_origin_frame(mgrs, lonlat, local)
    if utm is not None:  # read lat/lon like Autoware's LocalCartesianUTM; local_x/local_y where lat/lon lack
        return utm, local_only > 0, "utm_origin"
    what = (
        f"local_x/local_y are neither MGRS nor UTM offsets of the nodes' lat/lon (median disagreement "
        f"{median_m:.0f} m, not a constant offset)"
    )
    if local_only > 0:
        raise GeoError(
            f"{what} and {local_only} node(s) have only local_x/local_y, so no map frame fits both",
            where=str(map_path),
            hint="pass --origin LAT,LON (with --tolerant) to read the lat/lon only, or put a "
            f"{PROJECTOR_FILE} beside the map",
        )
    if problems is not None:
        problems.append(
            MapProblem(
                "map.local_coordinates_ignored",
                "warning",
                "file",
                None,
                f"{what}: the map is read from lat/lon; put a {PROJECTOR_FILE} beside the map to pin a frame",
            )
        )
    return _bbox_frame(has_latlon, map_path), False, "latlon_not_local"


def choose_frame(
    osm: OsmData,
    map_path: Path,
    origin: str = "",
    local_crs: str | None = None,
    problems: list[MapProblem] | None = None,
) -> tuple[MapFrame, bool, str]:
    """The map frame, whether node local_x/local_y are used as map coordinates, and the rule that decided.

    A warning about the choice (local_x/local_y ignored) goes to ``problems`` when given.
    """
    has_latlon = [n for n in osm.nodes.values() if _float(n.lat) is not None and _float(n.lon) is not None]
    has_local = [n for n in osm.nodes.values() if "local_x" in n.tags and "local_y" in n.tags]
    if origin:
        lat, lon = parse_origin(origin, str(map_path))
        if not has_latlon and has_local:
            raise GeoError(
                "--origin was given but the map has no lat/lon, only local coordinates",
                where=str(map_path),
                hint="drop --origin and pass --local-crs to georeference the local frame",
            )
        return MapFrame.transverse_mercator(lat, lon), False, "origin"
    info = read_projector_info(map_path)
    if info is not None:
        frame, use_local = _frame_from_projector(info, str(map_path.parent / PROJECTOR_FILE), local_crs)
        return frame, use_local and bool(has_local), "projector_file"
    if has_local:
        codes = {n.tags.get("mgrs_code", "")[:5].upper() for n in has_local if n.tags.get("mgrs_code")}
        square = None
        if len(codes) == 1:
            code = next(iter(codes))
            try:
                MapFrame.mgrs(code)
                square = code
            except GeoError:
                square = None
        if square is None and has_latlon:
            n0 = has_latlon[0]
            square = mgrs_square_of(float(n0.lat), float(n0.lon))
        if square is not None and has_latlon:
            return _local_frame(square, has_latlon, has_local, map_path, problems)
        if not has_latlon:
            return MapFrame.local(local_crs), True, "local_only"
    if has_latlon:
        return _bbox_frame(has_latlon, map_path), False, "bbox_centre"
    return MapFrame.local(local_crs), False, "empty"


def node_coordinates(
    osm: OsmData, frame: MapFrame, use_local: bool, problems: list[MapProblem]
) -> dict[int, tuple[float, float, float]]:
    """Map-frame (x, y, z) of every node whose coordinates are valid; bad nodes become problems."""
    ids = list(osm.nodes)
    n = len(ids)
    nodes = list(osm.nodes.values())
    lat = np.array([_num(nd.lat) for nd in nodes], dtype=np.float64)  # NaN: no value (as _float's None)
    lon = np.array([_num(nd.lon) for nd in nodes], dtype=np.float64)
    lx = np.array([_num(nd.tags.get("local_x")) for nd in nodes], dtype=np.float64)
    ly = np.array([_num(nd.tags.get("local_y")) for nd in nodes], dtype=np.float64)
    ele = np.array([_num(nd.tags.get("ele")) for nd in nodes], dtype=np.float64)
    ele[~np.isfinite(ele)] = 0.0
    ll_ok = np.isfinite(lat) & np.isfinite(lon) & (np.abs(lat) <= 90) & (np.abs(lon) <= 180)
    loc_ok = np.isfinite(lx) & np.isfinite(ly)
    xy = np.full((n, 2), np.nan)
    if frame.georeferenced and ll_ok.any():
        xy[ll_ok] = frame.from_wgs84(np.column_stack([lon[ll_ok], lat[ll_ok]]))
    if use_local:
        both = loc_ok & ll_ok & np.isfinite(xy[:, 0])
        if both.any():
            err = np.hypot(xy[both, 0] - lx[both], xy[both, 1] - ly[both])
            bad = np.flatnonzero(both)[err > LOCAL_AGREEMENT_M]
            for i in bad[:20]:
                problems.append(
                    MapProblem(
                        "node.local_latlon_mismatch",
                        "warning",
                        "node",
                        ids[i],
                        f"local_x/local_y and lat/lon disagree by {float(np.hypot(*(xy[i] - (lx[i], ly[i])))):.3f} m",
                    )
                )
        xy[loc_ok] = np.column_stack([lx[loc_ok], ly[loc_ok]])
    out: dict[int, tuple[float, float, float]] = {}
    ok_rows = np.isfinite(xy).all(axis=1).tolist()
    for nid, ok, x, y, z in zip(ids, ok_rows, xy[:, 0].tolist(), xy[:, 1].tolist(), ele.tolist(), strict=True):
        if ok:
            out[nid] = (x, y, z)
        else:
            problems.append(
                MapProblem("node.invalid_coordinates", "error", "node", nid, "node has no valid lat/lon or local_x/y")
            )
    return out
