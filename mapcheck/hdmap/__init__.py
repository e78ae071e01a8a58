"""HD maps: Lanelet2 OSM and GeoJSON readers, the stop-line model, intersections."""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mapcheck.config import Config
from mapcheck.errors import InputNotFoundError, MapError
from mapcheck.hdmap.frames import PROJECTOR_FILE
from mapcheck.hdmap.model import HDMap, ImplicitStopLine, Intersection, Lanelet, MapProblem, StopLine

if TYPE_CHECKING:
    from mapcheck.hdmap.geojson import load_geojson as load_geojson  # as before: attributes of the package
    from mapcheck.hdmap.geojson import stop_lines_feature_collection, write_geojson
    from mapcheck.hdmap.lanelet2 import load_lanelet2 as load_lanelet2

_LAZY = {  # imported when first used: map info of a Lanelet2 map needs no GeoJSON code, --help neither
    "load_geojson": "geojson",
    "load_lanelet2": "lanelet2",
    "stop_lines_feature_collection": "geojson",
    "write_geojson": "geojson",
}

MAP_FILE = "lanelet2_map.osm"

__all__ = [
    "HDMap",
    "ImplicitStopLine",
    "Intersection",
    "Lanelet",
    "MapProblem",
    "StopLine",
    "load_map",
    "map_file_of",
    "stop_lines_feature_collection",
    "write_geojson",
]


def __getattr__(name: str) -> Any:
    """The readers and writers of ``_LAZY``, imported on first use."""
    if name in _LAZY:
        return getattr(importlib.import_module(f"mapcheck.hdmap.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _sniff(path: Path) -> str:
    with path.open("rb") as fh:
        head = fh.read(512).removeprefix(b"\xef\xbb\xbf").lstrip()  # a UTF-8 BOM is allowed
    if head.startswith(b"{"):
        return "geojson"
    if head.startswith(b"<"):
        return "osm"
    return "unknown"


def map_file_of(path: str | Path) -> Path:
    """The map file MAP names: MAP itself, or the lanelet2_map.osm of a map folder (Autoware's layout).

    A map folder holds ``lanelet2_map.osm`` and the ``map_projector_info.yaml`` that pins its frame.
    """
    p = Path(path)
    if not p.exists():
        raise InputNotFoundError(f"map file not found: {p}", hint="check the MAP path")
    if not p.is_dir():
        return p
    missing = [name for name in (MAP_FILE, PROJECTOR_FILE) if not (p / name).is_file()]
    if missing:
        raise MapError(
            f"the map folder has no {' and no '.join(missing)}",
            where=str(p),
            hint=f"put the Lanelet2 map in it as {MAP_FILE} beside its {PROJECTOR_FILE}, or pass the .osm or "
            ".geojson file",
        )
    return p / MAP_FILE


def load_map(
    path: str | Path,
    config: Config | None = None,
    *,
    origin: str | None = None,
    local_crs: str | None = None,
    tolerant: bool | None = None,
) -> HDMap:
    """Load a Lanelet2 OSM or GeoJSON map, or a map folder (``map_file_of``), into its map frame.

    Strict (default): any error-severity problem raises MapError naming the first one and the count.
    Tolerant: what is valid loads and the problems are on ``HDMap.problems``.
    """
    cfg = config or Config.default()
    p = map_file_of(path)
    org = cfg.get("map", "origin") if origin is None else origin
    crs = (cfg.get("map", "local_crs") or None) if local_crs is None else local_crs
    tol = bool(cfg.get("map", "tolerant")) if tolerant is None else tolerant
    merge_m = float(cfg.get("map", "intersection_merge_m"))
    kind = _sniff(p)
    if kind == "geojson" or (kind == "unknown" and p.suffix.lower() in (".geojson", ".json")):
        from mapcheck.hdmap.geojson import load_geojson

        hdmap = load_geojson(p, org, merge_m)
    elif kind == "osm":
        from mapcheck.hdmap.lanelet2 import load_lanelet2

        hdmap = load_lanelet2(p, org, crs, bool(cfg.get("map", "implicit_from_lanelet_end")), merge_m)
    else:
        raise MapError("not a map: neither OSM XML nor GeoJSON", where=str(p), hint="pass a Lanelet2 .osm or .geojson")
    errors = [pr for pr in hdmap.problems if pr.severity == "error"]
    if errors and not tol:
        raise MapError(
            f"{len(errors)} problem(s) in the map; first: {errors[0]}",
            where=str(p),
            hint="fix the map, or pass --tolerant to load what is valid and list the problems",
        )
    return hdmap
