"""Safe parsing and in-place editing of OSM XML (nodes, ways, relations), keeping ids unique and order stable."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from mapcheck.errors import MapError
from mapcheck.hdmap import HDMap
from mapcheck.typing import FloatArray

_FORBIDDEN = (b"<!DOCTYPE", b"<!ENTITY", b"<!doctype", b"<!entity")


def parse_osm_tree(path: Path) -> ET.ElementTree[ET.Element]:
    """Parse OSM XML after refusing DTDs and entity declarations."""
    data = path.read_bytes()
    if any(m in data for m in _FORBIDDEN):
        raise MapError(
            "the map declares a DTD or XML entities, which mapcheck refuses to expand",
            where=str(path),
            hint="remove the <!DOCTYPE>/<!ENTITY> declarations",
        )
    try:
        return ET.ElementTree(ET.fromstring(data))
    except ET.ParseError as exc:
        raise MapError(f"map is not well-formed XML ({exc})", where=str(path), hint="check the file") from exc


class OsmEditor:
    """Index over an OSM element tree with the edits the stale map needs."""

    def __init__(self, tree: ET.ElementTree[ET.Element], hd: HDMap) -> None:
        self.root = tree.getroot()
        self.hd = hd
        self.nodes = {int(e.get("id", "0")): e for e in self.root.findall("node")}
        self.ways = {int(e.get("id", "0")): e for e in self.root.findall("way")}
        self.rels = {int(e.get("id", "0")): e for e in self.root.findall("relation")}
        ids = list(self.nodes) + list(self.ways) + list(self.rels)
        self.next_id = max([0, *ids]) + 1
        self.new_nodes: list[ET.Element] = []
        self.new_ways: list[ET.Element] = []
        self.new_rels: list[ET.Element] = []
        self._maybe_unused: set[int] = set()

    def _id(self) -> int:
        i = self.next_id
        self.next_id += 1
        return i

    def refs(self, wid: int) -> list[int]:
        """Node ids of a way, in order."""
        return [int(nd.get("ref", "0")) for nd in self.ways[wid].findall("nd")]

    def node_tags(self, nid: int) -> dict[str, str]:
        """Tags of a node."""
        return {t.get("k", ""): t.get("v", "") for t in self.nodes[nid].findall("tag")}

    def add_node(self, xy: FloatArray, like: int | None, dz_m: float = 0.0) -> int:
        """A new node at map ``xy``; ele and local-coordinate convention copied from node ``like``."""
        nid = self._id()
        el = ET.Element("node", {"id": str(nid), "visible": "true", "version": "1"})
        tags = self.node_tags(like) if like is not None and like in self.nodes else {}
        src = self.nodes.get(like) if like is not None else None
        lat_known = src is None or (src.get("lat", "") != "" and src.get("lon", "") != "")
        if lat_known and self.hd.frame.crs is not None:
            lon, lat = self.hd.frame.to_wgs84(np.asarray(xy).reshape(1, 2))[0]
            el.set("lat", f"{lat:.10f}")
            el.set("lon", f"{lon:.10f}")
        else:
            el.set("lat", "")
            el.set("lon", "")
        out_tags: dict[str, str] = {}
        if "local_x" in tags and "local_y" in tags and like is not None:
            old = self._xy_of_node(like)
            try:
                lx, ly = float(tags["local_x"]), float(tags["local_y"])
                out_tags["local_x"] = f"{lx + float(xy[0] - old[0]):.4f}"
                out_tags["local_y"] = f"{ly + float(xy[1] - old[1]):.4f}"
            except ValueError:
                pass
        for k in ("mgrs_code",):
            if k in tags:
                out_tags[k] = tags[k]
        try:
            ele = float(tags.get("ele", "0") or 0.0) + dz_m
        except ValueError:
            ele = dz_m
        out_tags["ele"] = f"{ele:.3f}"
        for k, v in out_tags.items():
            ET.SubElement(el, "tag", {"k": k, "v": v})
        self.nodes[nid] = el
        self.new_nodes.append(el)
        return nid

    def _xy_of_node(self, nid: int) -> FloatArray:
        cache = self._node_xy_cache()
        if nid in cache:
            return cache[nid]
        el = self.nodes[nid]
        lon, lat = float(el.get("lon") or "nan"), float(el.get("lat") or "nan")
        return np.asarray(self.hd.frame.from_wgs84(np.array([[lon, lat]]))[0], dtype=np.float64)

    def _node_xy_cache(self) -> dict[int, FloatArray]:
        if not hasattr(self, "_xy_cache"):
            cache: dict[int, FloatArray] = {}
            for wid, (_, xy) in self.hd.extra_ways.items():
                if wid in self.ways:
                    for r, p in zip(self.refs(wid), xy, strict=False):
                        cache[r] = p
            for sl in self.hd.stop_lines.values():
                if sl.id in self.ways:
                    for r, p in zip(self.refs(sl.id), sl.xy_m, strict=False):
                        cache[r] = p
            self._xy_cache = cache
        return self._xy_cache

    def add_way(self, node_ids: list[int], tags: dict[str, str]) -> int:
        """A new way over existing nodes; returns its id."""
        wid = self._id()
        el = ET.Element("way", {"id": str(wid), "visible": "true", "version": "1"})
        for n in node_ids:
            ET.SubElement(el, "nd", {"ref": str(n)})
        for k, v in tags.items():
            ET.SubElement(el, "tag", {"k": k, "v": v})
        self.ways[wid] = el
        self.new_ways.append(el)
        return wid

    def add_relation(self, members: list[tuple[str, int, str]], tags: dict[str, str]) -> int:
        """A new relation of (type, ref, role) members; returns its id."""
        rid = self._id()
        el = ET.Element("relation", {"id": str(rid), "visible": "true", "version": "1"})
        for t, ref, role in members:
            ET.SubElement(el, "member", {"type": t, "ref": str(ref), "role": role})
        for k, v in tags.items():
            ET.SubElement(el, "tag", {"k": k, "v": v})
        self.rels[rid] = el
        self.new_rels.append(el)
        return rid

    def node_use(self) -> dict[int, int]:
        """How many ways and relations reference each node."""
        use: dict[int, int] = {}
        for w in self.ways.values():
            for nd in w.findall("nd"):
                r = int(nd.get("ref", "0"))
                use[r] = use.get(r, 0) + 1
        for rel in self.rels.values():
            for m in rel.findall("member"):
                if m.get("type") == "node":
                    r = int(m.get("ref", "0"))
                    use[r] = use.get(r, 0) + 1
        return use

    def remove_way(self, wid: int) -> None:
        """Remove a way (its nodes stay; see drop_unused_nodes)."""
        el = self.ways.pop(wid)
        self._detach(el)

    def remove_relation(self, rid: int) -> None:
        """Remove a relation."""
        el = self.rels.pop(rid)
        self._detach(el)

    def _detach(self, el: ET.Element) -> None:
        for lst in (self.new_nodes, self.new_ways, self.new_rels):
            if el in lst:
                lst.remove(el)
                return
        self.root.remove(el)

    def drop_unused_nodes(self, candidates: set[int]) -> None:
        """Remove those of ``candidates`` that nothing references any more (checked once, when writing)."""
        self._maybe_unused |= candidates

    def _flush_unused(self) -> None:
        if not self._maybe_unused:
            return
        use = self.node_use()
        for n in sorted(self._maybe_unused):
            if use.get(n, 0) == 0 and n in self.nodes:
                el = self.nodes.pop(n)
                self._detach(el)
        self._maybe_unused = set()

    def relations_referencing(self, kind: str, ref: int) -> list[int]:
        """Ids of relations with a member of ``kind`` (node|way|relation) and id ``ref``."""
        out = []
        for rid, rel in self.rels.items():
            if any(m.get("type") == kind and int(m.get("ref", "0")) == ref for m in rel.findall("member")):
                out.append(rid)
        return sorted(out)

    def to_bytes(self) -> bytes:
        """The edited document (new nodes after the nodes, new ways after the ways, new relations last)."""
        self._flush_unused()
        children = list(self.root)
        last_node = max((i for i, c in enumerate(children) if c.tag == "node"), default=-1)
        for k, el in enumerate(self.new_nodes):
            self.root.insert(last_node + 1 + k, el)
        children = list(self.root)
        last_way = max((i for i, c in enumerate(children) if c.tag in ("node", "way")), default=-1)
        for k, el in enumerate(self.new_ways):
            self.root.insert(last_way + 1 + k, el)
        for el in self.new_rels:
            self.root.append(el)
        self.new_nodes, self.new_ways, self.new_rels = [], [], []
        ET.indent(self.root, space="  ")
        data: bytes = ET.tostring(self.root, encoding="utf-8", xml_declaration=True)
        return data + b"\n"
