"""Write a Lanelet2 map with the proposed corrections applied (``validate --write-fixed-map``).

Moved lines get new nodes at their observed position (the old nodes may be shared with lanelet bounds, so they
stay); missing lines are removed with their regulatory-element memberships; new lines are added unreferenced.
Changed and added ways carry ``mapcheck:finding`` so reviewers can find them.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Sequence
from pathlib import Path

from mapcheck.changes.findings import Finding
from mapcheck.errors import MapError
from mapcheck.hdmap import HDMap, load_map
from mapcheck.hdmap.osm import _check_no_entities
from mapcheck.io import write_bytes_atomic
from mapcheck.typing import FloatArray


def check_fixed_map_source(map_path: str | Path) -> None:
    """Raise MapError unless ``map_path`` is a map ``--write-fixed-map`` can rewrite (Lanelet2 OSM)."""
    src = Path(map_path)
    if src.suffix.lower() not in (".osm", ".xml"):
        raise MapError("--write-fixed-map needs a Lanelet2 .osm map", where=str(src), hint="drop --write-fixed-map")


def write_fixed_map(
    map_path: str | Path, findings: Sequence[Finding], out_path: str | Path, hdmap: HDMap | None = None
) -> int:
    """Apply moved/missing/new findings to the OSM at ``map_path``; returns the number of changes written.

    ``hdmap`` is the map as the findings were made on (its frame converts their geometry); loaded if None.
    """
    src = Path(map_path)
    check_fixed_map_source(src)
    hd = hdmap if hdmap is not None else load_map(src, tolerant=True)
    _check_no_entities(src)
    tree = ET.parse(src)
    root = tree.getroot()
    ways = {int(w.get("id", "0")): w for w in root.iter("way")}
    ids = [int(e.get("id", "0")) for e in root if e.tag in ("node", "way", "relation")]
    next_id = max(ids + [0]) + 1
    uses_local = any(t.get("k") == "local_x" for t in root.iter("tag"))
    has_latlon = any(n.get("lat") for n in root.iter("node"))

    def add_nodes(xy: FloatArray) -> list[int]:
        nonlocal next_id
        out = []
        lonlat = hd.frame.to_wgs84(xy) if (has_latlon and hd.frame.georeferenced) else None
        for k, (x, y) in enumerate(xy):
            nid = next_id
            next_id += 1
            attrs = {"id": str(nid)}
            if lonlat is not None:
                attrs["lat"], attrs["lon"] = f"{lonlat[k, 1]:.11f}", f"{lonlat[k, 0]:.11f}"
            else:
                attrs["lat"], attrs["lon"] = "", ""
            node = ET.Element("node", attrs)
            if uses_local:
                ET.SubElement(node, "tag", {"k": "local_x", "v": f"{x:.4f}"})
                ET.SubElement(node, "tag", {"k": "local_y", "v": f"{y:.4f}"})
            root.insert(0, node)
            out.append(nid)
        return out

    def set_tag(way: ET.Element, k: str, v: str) -> None:
        for t in way.findall("tag"):
            if t.get("k") == k:
                t.set("v", v)
                return
        ET.SubElement(way, "tag", {"k": k, "v": v})

    n = 0
    for f in findings:
        if f.finding == "moved" and f.stop_line_id in ways and f.observed_xy_m is not None:
            way = ways[f.stop_line_id]
            for nd in way.findall("nd"):
                way.remove(nd)
            for i, nid in enumerate(add_nodes(f.observed_xy_m)):
                way.insert(i, ET.Element("nd", {"ref": str(nid)}))
            set_tag(way, "mapcheck:finding", "moved")
            n += 1
        elif f.finding == "missing" and f.stop_line_id in ways:
            root.remove(ways[f.stop_line_id])
            for rel in root.iter("relation"):
                for m in rel.findall("member"):
                    if m.get("type") == "way" and m.get("ref") == str(f.stop_line_id):
                        rel.remove(m)
            n += 1
        elif f.finding == "new" and f.observed_xy_m is not None:
            refs = add_nodes(f.observed_xy_m)
            way = ET.SubElement(root, "way", {"id": str(next_id)})
            next_id += 1
            for r in refs:
                ET.SubElement(way, "nd", {"ref": str(r)})
            set_tag(way, "type", "stop_line")
            set_tag(way, "mapcheck:finding", "new")
            n += 1
    ET.indent(tree, space="  ")
    write_bytes_atomic(out_path, ET.tostring(root, encoding="utf-8", xml_declaration=True))
    return n
