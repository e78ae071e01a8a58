"""Safe, streaming OSM XML parsing into plain records (nodes, ways, relations).

Entity declarations are refused before parsing, so no entity can expand (no billion laughs, no external
entities). Parsing streams with ``iterparse`` and clears elements as it goes, so large maps stay in bounds.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

from mapcheck.errors import InputNotFoundError, MapError
from mapcheck.hdmap.model import MapProblem


@dataclass
class OsmNode:
    """A raw node: lat/lon strings may be empty; tags hold local_x/local_y/ele/mgrs_code where present."""

    id: int
    lat: str
    lon: str
    tags: dict[str, str]


@dataclass
class OsmWay:
    """A raw way: node refs in order and tags."""

    id: int
    refs: list[int]
    tags: dict[str, str]


@dataclass
class OsmRelation:
    """A raw relation: members (type, role, ref) and tags."""

    id: int
    members: list[tuple[str, str, int]]
    tags: dict[str, str]


@dataclass
class OsmData:
    """All records of one OSM file plus the problems found while reading it."""

    nodes: dict[int, OsmNode] = field(default_factory=dict)
    ways: dict[int, OsmWay] = field(default_factory=dict)
    relations: dict[int, OsmRelation] = field(default_factory=dict)
    problems: list[MapProblem] = field(default_factory=list)
    generator: str = ""


_FORBIDDEN = (b"<!DOCTYPE", b"<!ENTITY", b"<!doctype", b"<!entity")


def _check_no_entities(path: Path) -> None:
    """Refuse DTDs and entity declarations anywhere in the file (streamed in 1 MiB chunks)."""
    tail = b""
    with path.open("rb") as fh:
        while chunk := fh.read(1 << 20):
            window = tail + chunk
            for marker in _FORBIDDEN:
                if marker in window:
                    raise MapError(
                        "the map declares a DTD or XML entities, which mapcheck refuses to expand",
                        where=str(path),
                        hint="remove the <!DOCTYPE>/<!ENTITY> declarations from the file",
                    )
            tail = window[-16:]


def _int_id(raw: str | None, kind: str, problems: list[MapProblem]) -> int | None:
    try:
        return int(raw) if raw is not None else None
    except ValueError:
        problems.append(MapProblem(f"{kind}.invalid_id", "error", kind, None, f"id {raw!r} is not an integer"))
        return None


def parse_osm(path: str | Path) -> OsmData:
    """Parse an OSM XML file; raises MapError for files that are not (complete) OSM XML."""
    p = Path(path)
    if not p.is_file():
        raise InputNotFoundError(f"map file not found: {p}", hint="check the MAP path")
    _check_no_entities(p)
    data = OsmData()
    problems = data.problems
    root_seen = False
    try:
        for event, elem in ET.iterparse(p, events=("start", "end")):
            if event == "start":
                if not root_seen:
                    root_seen = True
                    if elem.tag != "osm":
                        raise MapError(
                            f"not an OSM map (root element <{elem.tag}>)",
                            where=str(p),
                            hint="pass a Lanelet2 .osm or a GeoJSON map",
                        )
                    data.generator = elem.get("generator", "")
                continue
            tag = elem.tag
            if tag not in ("node", "way", "relation"):
                continue
            tags = {t.get("k", ""): t.get("v", "") for t in elem.findall("tag")}
            eid = _int_id(elem.get("id"), tag, problems)
            if eid is None:
                elem.clear()
                continue
            if tag == "node":
                if eid in data.nodes:
                    problems.append(MapProblem("node.duplicate_id", "error", "node", eid, "duplicate node id"))
                data.nodes[eid] = OsmNode(eid, elem.get("lat", ""), elem.get("lon", ""), tags)
            elif tag == "way":
                refs: list[int] = []
                for nd in elem.findall("nd"):
                    r = _int_id(nd.get("ref"), "way", problems)
                    if r is not None:
                        refs.append(r)
                if eid in data.ways:
                    problems.append(MapProblem("way.duplicate_id", "error", "way", eid, "duplicate way id"))
                data.ways[eid] = OsmWay(eid, refs, tags)
            else:
                members: list[tuple[str, str, int]] = []
                for m in elem.findall("member"):
                    r = _int_id(m.get("ref"), "relation", problems)
                    if r is not None:
                        members.append((m.get("type", ""), m.get("role", ""), r))
                if eid in data.relations:
                    problems.append(
                        MapProblem("relation.duplicate_id", "error", "relation", eid, "duplicate relation id")
                    )
                data.relations[eid] = OsmRelation(eid, members, tags)
            elem.clear()
    except ET.ParseError as exc:
        raise MapError(
            f"the map is not well-formed XML ({exc})",
            where=str(p),
            hint="the file may be truncated or not a map; re-export it",
        ) from exc
    if not root_seen:
        raise MapError("the map file is empty", where=str(p), hint="pass a Lanelet2 .osm or a GeoJSON map")
    return data
