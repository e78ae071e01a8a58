"""A simulated world: the static scene around an HD map, as stored in DIR/world.json.

``load_world(dir)`` reads it; ``mapcheck.sim.raster.rasterize(world)`` rasterizes it into the
:class:`~mapcheck.sim.scene.Scene` the sensor models consume. All geometry is in the map frame of DIR/map.osm
(metres); the frame is the transverse Mercator at ``origin`` (also in DIR/map_projector_info.yaml), or the
frame the map reader chose for ``--from-map`` worlds (``crs``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mapcheck.errors import InputError, InputNotFoundError
from mapcheck.geo import MapFrame
from mapcheck.typing import FloatArray

WORLD_FORMAT = "mapcheck-world"
WORLD_VERSION = 1


@dataclass(frozen=True)
class PaintMark:
    """A painted marking: ``kind`` solid | dashed | stop_line | zebra; ``dash_m`` (on, off) or None.

    ``xy_m`` (K, 2) is the marking's centreline; it is ``width_m`` wide (for a zebra: the crossing's width along
    the road, stripes ``dash_m`` long across it). ``map_id`` is the way id in map.osm (0: not in the map).
    """

    kind: str
    xy_m: FloatArray
    width_m: float
    visibility: float
    dash_m: tuple[float, float] | None = None
    map_id: int = 0


@dataclass(frozen=True)
class Surface:
    """Ground polygons (each [exterior, *holes]) of one material and height, drawn in list order."""

    material: str  # asphalt | concrete | grass | soil
    z_m: float
    polygons: list[list[FloatArray]]


@dataclass(frozen=True)
class StopLineTruth:
    """A stop line of the true map and its paint."""

    id: int  # way id in map.osm
    xy_m: FloatArray  # (K, 2)
    visibility: float
    width_m: float
    intersection_id: int
    lanelet_ids: tuple[int, ...]
    control: str  # traffic_light | traffic_sign | unknown
    crosswalk_lanelet_id: int = 0


@dataclass(frozen=True)
class CrosswalkPath:
    """Where pedestrians cross: (2, 2) from sidewalk to sidewalk."""

    id: int  # crosswalk lanelet id (0: none in the map)
    xy_m: FloatArray
    intersection_id: int


@dataclass(frozen=True)
class TrafficDemand:
    """How much traffic a drive should spawn in this world."""

    vehicles: int
    pedestrians: int
    vehicle_speed_mps: tuple[float, float] = (6.0, 13.9)
    pedestrian_speed_mps: tuple[float, float] = (1.0, 1.6)


@dataclass(frozen=True)
class World:
    """The static world: surfaces, paint, objects, traffic demand and the truth about stop lines.

    Object arrays: ``buildings`` (N, 6) cx, cy, yaw_rad, length_m, width_m, height_m; ``trees`` (N, 4) cx, cy,
    crown_radius_m, height_m; ``poles`` (N, 3) cx, cy, height_m; ``parked_cars`` (N, 5) cx, cy, yaw_rad,
    length_m, width_m (height 1.5 m).
    """

    seed: int
    style: str  # grid | irregular | arterial | curved | from-map
    origin_lat: float
    origin_lon: float
    bounds_m: tuple[float, float, float, float]
    surfaces: list[Surface]
    paint: list[PaintMark]
    stop_lines_truth: list[StopLineTruth]
    intersections: list[dict[str, Any]]
    buildings: FloatArray
    trees: FloatArray
    poles: FloatArray
    parked_cars: FloatArray
    traffic_demand: TrafficDemand
    crosswalk_paths: list[CrosswalkPath]
    crs: str | None = None  # the map frame as PROJ string (None: transverse Mercator at the origin)
    source_map: str = ""
    default_ground: str = "grass"
    default_ground_z_m: float = 0.12
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def frame(self) -> MapFrame:
        """The map frame of map.osm and of every coordinate here."""
        kind = str(self.extra.get("frame_kind", "tmerc"))
        if kind == "local":
            return MapFrame.local(self.crs)
        if kind == "mgrs" and self.extra.get("mgrs_code"):
            return MapFrame.mgrs(str(self.extra["mgrs_code"]))
        if self.crs is None or kind == "tmerc":
            return MapFrame.transverse_mercator(self.origin_lat, self.origin_lon)
        return MapFrame(crs=self.crs, origin_lat=self.origin_lat, origin_lon=self.origin_lon, kind=kind)

    def to_json(self) -> dict[str, Any]:
        """The world.json document."""
        return {
            "format": WORLD_FORMAT,
            "version": WORLD_VERSION,
            "seed": self.seed,
            "style": self.style,
            "origin": {"lat": self.origin_lat, "lon": self.origin_lon},
            "crs": self.crs,
            "source_map": self.source_map,
            "bounds_m": [round(v, 3) for v in self.bounds_m],
            "default_ground": {"material": self.default_ground, "z_m": self.default_ground_z_m},
            "surfaces": [
                {"material": s.material, "z_m": s.z_m, "polygons": [[_r(r) for r in poly] for poly in s.polygons]}
                for s in self.surfaces
            ],
            "paint": [
                {
                    "kind": p.kind,
                    "xy_m": _r(p.xy_m),
                    "width_m": round(p.width_m, 3),
                    "visibility": round(p.visibility, 4),
                    "dash_m": list(p.dash_m) if p.dash_m else None,
                    "map_id": p.map_id,
                }
                for p in self.paint
            ],
            "stop_lines": [
                {
                    "id": s.id,
                    "xy_m": _r(s.xy_m),
                    "visibility": round(s.visibility, 4),
                    "width_m": round(s.width_m, 3),
                    "intersection_id": s.intersection_id,
                    "lanelet_ids": list(s.lanelet_ids),
                    "control": s.control,
                    "crosswalk_lanelet_id": s.crosswalk_lanelet_id,
                }
                for s in self.stop_lines_truth
            ],
            "intersections": self.intersections,
            "objects": {
                "buildings": _r(self.buildings),
                "trees": _r(self.trees),
                "poles": _r(self.poles),
                "parked_cars": _r(self.parked_cars),
            },
            "traffic": {
                "vehicles": self.traffic_demand.vehicles,
                "pedestrians": self.traffic_demand.pedestrians,
                "vehicle_speed_mps": list(self.traffic_demand.vehicle_speed_mps),
                "pedestrian_speed_mps": list(self.traffic_demand.pedestrian_speed_mps),
                "crosswalk_paths": [
                    {"id": c.id, "xy_m": _r(c.xy_m), "intersection_id": c.intersection_id} for c in self.crosswalk_paths
                ],
            },
            "extra": self.extra,
        }

    @classmethod
    def from_json(cls, doc: dict[str, Any], where: str = "world.json") -> World:
        """Parse a world.json document."""
        if doc.get("format") != WORLD_FORMAT:
            raise InputError("not a mapcheck world file", where=where, hint="create one with `mapcheck simulate world`")
        if int(doc.get("version", 0)) > WORLD_VERSION:
            raise InputError(f"world.json version {doc.get('version')} is newer than supported", where=where)
        try:
            objs, traffic = doc["objects"], doc["traffic"]
            return cls(
                seed=int(doc["seed"]),
                style=str(doc["style"]),
                origin_lat=float(doc["origin"]["lat"]),
                origin_lon=float(doc["origin"]["lon"]),
                bounds_m=(
                    float(doc["bounds_m"][0]),
                    float(doc["bounds_m"][1]),
                    float(doc["bounds_m"][2]),
                    float(doc["bounds_m"][3]),
                ),
                surfaces=[
                    Surface(s["material"], float(s["z_m"]), [[_a(r) for r in poly] for poly in s["polygons"]])
                    for s in doc["surfaces"]
                ],
                paint=[
                    PaintMark(
                        p["kind"],
                        _a(p["xy_m"]),
                        float(p["width_m"]),
                        float(p["visibility"]),
                        (float(p["dash_m"][0]), float(p["dash_m"][1])) if p.get("dash_m") else None,
                        int(p.get("map_id", 0)),
                    )
                    for p in doc["paint"]
                ],
                stop_lines_truth=[
                    StopLineTruth(
                        int(s["id"]),
                        _a(s["xy_m"]),
                        float(s["visibility"]),
                        float(s["width_m"]),
                        int(s["intersection_id"]),
                        tuple(int(i) for i in s["lanelet_ids"]),
                        str(s["control"]),
                        int(s.get("crosswalk_lanelet_id", 0)),
                    )
                    for s in doc["stop_lines"]
                ],
                intersections=list(doc["intersections"]),
                buildings=_a(objs["buildings"], 6),
                trees=_a(objs["trees"], 4),
                poles=_a(objs["poles"], 3),
                parked_cars=_a(objs["parked_cars"], 5),
                traffic_demand=TrafficDemand(
                    int(traffic["vehicles"]),
                    int(traffic["pedestrians"]),
                    tuple(traffic.get("vehicle_speed_mps", (6.0, 13.9))),
                    tuple(traffic.get("pedestrian_speed_mps", (1.0, 1.6))),
                ),
                crosswalk_paths=[
                    CrosswalkPath(int(c["id"]), _a(c["xy_m"]), int(c["intersection_id"]))
                    for c in traffic["crosswalk_paths"]
                ],
                crs=doc.get("crs"),
                source_map=str(doc.get("source_map", "")),
                default_ground=str(doc.get("default_ground", {}).get("material", "grass")),
                default_ground_z_m=float(doc.get("default_ground", {}).get("z_m", 0.12)),
                extra=dict(doc.get("extra", {})),
            )
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise InputError(f"world.json is malformed ({exc!r})", where=where, hint="regenerate the world") from exc


def _r(a: Any) -> Any:
    return np.round(np.asarray(a, dtype=np.float64), 3).tolist()


def _a(v: Any, cols: int = 2) -> FloatArray:
    a = np.asarray(v, dtype=np.float64)
    return a.reshape(-1, cols) if a.size or cols != 2 else a.reshape(0, 2)


def world_json_text(world: World) -> str:
    """Deterministic world.json text."""
    return json.dumps(world.to_json(), separators=(",", ":"), sort_keys=False) + "\n"


def load_world(path: str | Path) -> World:
    """Read DIR/world.json (``path`` is the world folder or the json file itself)."""
    p = Path(path)
    f = p / "world.json" if p.is_dir() else p
    if not f.is_file():
        raise InputNotFoundError(f"no world.json at {p}", hint="create a world with `mapcheck simulate world`")
    try:
        doc = json.loads(f.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"world.json is not valid JSON ({exc})", where=str(f), hint="regenerate the world") from exc
    return World.from_json(doc, str(f))
