"""A minimal Lanelet2 OSM model (nodes, ways, relations in the map frame) and its writers.

The simulator builds the true HD map with :class:`OsmBuilder`, then writes it as Lanelet2 OSM (lat/lon from the
map frame's transverse Mercator, ``ele`` per node), Autoware's ``map_projector_info.yaml`` and a GeoJSON of the
stop lines. Ids are positive and assigned in creation order, so the same build gives byte-identical files.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from mapcheck.geo import MapFrame
from mapcheck.io import write_text_atomic
from mapcheck.typing import FloatArray


@dataclass
class OsmWay:
    """A way: node ids and tags."""

    nodes: list[int]
    tags: dict[str, str]


@dataclass
class OsmRelation:
    """A relation: members (type, ref, role) and tags."""

    members: list[tuple[str, int, str]]
    tags: dict[str, str]


@dataclass
class OsmBuilder:
    """Accumulates nodes (map-frame x, y, z in metres), ways and relations with one shared id counter."""

    nodes: dict[int, tuple[float, float, float]] = field(default_factory=dict)
    ways: dict[int, OsmWay] = field(default_factory=dict)
    relations: dict[int, OsmRelation] = field(default_factory=dict)
    next_id: int = 1

    def _new_id(self) -> int:
        i = self.next_id
        self.next_id += 1
        return i

    def add_node(self, x_m: float, y_m: float, z_m: float = 0.0) -> int:
        """A new node; coordinates are rounded to 0.1 mm so outputs are stable."""
        i = self._new_id()
        self.nodes[i] = (round(float(x_m), 4), round(float(y_m), 4), round(float(z_m), 4))
        return i

    def add_way(self, node_ids: list[int], tags: dict[str, str]) -> int:
        """A new way over existing nodes."""
        if len(node_ids) < 2:
            raise ValueError("a way needs at least two nodes")
        i = self._new_id()
        self.ways[i] = OsmWay(list(node_ids), dict(tags))
        return i

    def add_way_xy(self, xy_m: FloatArray, tags: dict[str, str], z_m: float = 0.0) -> int:
        """A new way with fresh nodes at (K, 2) map points."""
        ids = [self.add_node(float(x), float(y), z_m) for x, y in np.asarray(xy_m, dtype=np.float64)]
        return self.add_way(ids, tags)

    def add_relation(self, members: list[tuple[str, int, str]], tags: dict[str, str]) -> int:
        """A new relation; members are (type: node|way|relation, ref, role)."""
        i = self._new_id()
        self.relations[i] = OsmRelation(list(members), dict(tags))
        return i

    def way_xy(self, way_id: int) -> FloatArray:
        """(K, 2) map points of a way."""
        return np.array([self.nodes[n][:2] for n in self.ways[way_id].nodes], dtype=np.float64)


def _tags_xml(tags: dict[str, str], indent: str) -> list[str]:
    return [f"{indent}<tag k={quoteattr(k)} v={quoteattr(str(v))}/>" for k, v in tags.items()]


def osm_xml(osm: OsmBuilder, frame: MapFrame) -> str:
    """Lanelet2 OSM text: lat/lon (10 decimals, ~0.01 mm) from the map frame, ``ele`` from z."""
    ids = sorted(osm.nodes)
    xyz = np.array([osm.nodes[i] for i in ids], dtype=np.float64).reshape(-1, 3)
    lonlat = frame.to_wgs84(xyz[:, :2]) if len(ids) else np.zeros((0, 2))
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', '<osm version="0.6" generator="mapcheck-sim">']
    for k, i in enumerate(ids):
        lines.append(
            f'  <node id="{i}" visible="true" version="1" lat="{lonlat[k, 1]:.10f}" lon="{lonlat[k, 0]:.10f}">'
        )
        lines.append(f'    <tag k="ele" v="{xyz[k, 2]:.3f}"/>')
        lines.append("  </node>")
    for i in sorted(osm.ways):
        w = osm.ways[i]
        lines.append(f'  <way id="{i}" visible="true" version="1">')
        lines += [f'    <nd ref="{n}"/>' for n in w.nodes]
        lines += _tags_xml(w.tags, "    ")
        lines.append("  </way>")
    for i in sorted(osm.relations):
        r = osm.relations[i]
        lines.append(f'  <relation id="{i}" visible="true" version="1">')
        lines += [f'    <member type={quoteattr(t)} ref="{ref}" role={quoteattr(role)}/>' for t, ref, role in r.members]
        lines += _tags_xml(r.tags, "    ")
        lines.append("  </relation>")
    lines.append("</osm>")
    return "\n".join(lines) + "\n"


def projector_yaml(frame: MapFrame) -> str:
    """Autoware's map_projector_info.yaml that the readers turn back into ``frame``.

    MGRS, LocalCartesianUTM (a ``utm_offset`` frame) or TransverseMercator at the frame origin; Local without one.
    """
    if frame.origin_lat is None or frame.origin_lon is None:
        return "projector_type: Local\n"
    if frame.kind == "mgrs" and frame.mgrs_code:
        return f"projector_type: MGRS\nvertical_datum: WGS84\nmgrs_grid: {frame.mgrs_code}\n"
    kind = "LocalCartesianUTM" if frame.kind == "utm_offset" else "TransverseMercator"
    return (
        f"projector_type: {kind}\n"
        "vertical_datum: WGS84\n"
        "map_origin:\n"
        f"  latitude: {frame.origin_lat:.10f}\n"
        f"  longitude: {frame.origin_lon:.10f}\n"
        "  altitude: 0.0\n"
    )


def write_projector_yaml(path: str | Path, frame: MapFrame) -> None:
    """Write map_projector_info.yaml atomically."""
    write_text_atomic(path, projector_yaml(frame))


def stop_lines_geojson(lines: Sequence[tuple[int, FloatArray, Mapping[str, object]]], frame: MapFrame) -> str:
    """RFC 7946 FeatureCollection (WGS84 lon, lat) of stop lines: (id, (K, 2) map xy, extra properties)."""
    feats = []
    for sid, xy, props in lines:
        ll = frame.to_wgs84(xy)
        feats.append(
            {
                "type": "Feature",
                "id": int(sid),
                "geometry": {
                    "type": "LineString",
                    "coordinates": [[round(float(a), 10), round(float(b), 10)] for a, b in ll],
                },
                "properties": {"id": int(sid), "type": "stop_line", **props},
            }
        )
    return json.dumps({"type": "FeatureCollection", "features": feats}, indent=1) + "\n"
