"""Tiny Lanelet2 OSM maps written in code for the hdmap tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mapcheck.geo import MapFrame

ORIGIN = (49.0, 8.4)


class OsmBuilder:
    """Build a small Lanelet2 map in a local frame and write it with lat/lon and/or local_x/local_y."""

    def __init__(self, frame: MapFrame | None = None) -> None:
        self.frame = frame or MapFrame.transverse_mercator(*ORIGIN)
        self.nodes: list[tuple[int, float, float, float]] = []
        self.ways: list[tuple[int, list[int], dict[str, str]]] = []
        self.relations: list[tuple[int, list[tuple[str, str, int]], dict[str, str]]] = []
        self._next = 1000

    def nid(self) -> int:
        self._next += 1
        return self._next

    def node(self, x: float, y: float, z: float = 0.0) -> int:
        i = self.nid()
        self.nodes.append((i, x, y, z))
        return i

    def way(self, pts: list[tuple[float, float]], **tags: str) -> int:
        refs = [self.node(x, y) for x, y in pts]
        i = self.nid()
        self.ways.append((i, refs, dict(tags)))
        return i

    def way_refs(self, refs: list[int], **tags: str) -> int:
        i = self.nid()
        self.ways.append((i, refs, dict(tags)))
        return i

    def way_nodes(self, wid: int) -> list[int]:
        return next(refs for i, refs, _ in self.ways if i == wid)

    def relation(self, members: list[tuple[str, str, int]], **tags: str) -> int:
        i = self.nid()
        self.relations.append((i, members, dict(tags)))
        return i

    def lanelet(self, left: int, right: int, regs: tuple[int, ...] = ()) -> int:
        members = [("way", "left", left), ("way", "right", right)] + [
            ("relation", "regulatory_element", r) for r in regs
        ]
        return self.relation(members, type="lanelet", subtype="road")

    def write(
        self,
        path: Path,
        latlon: bool = True,
        local: bool = False,
        quote: str = '"',
        mgrs: str | None = None,
        ele: bool = False,
    ) -> Path:
        q = quote
        lines = [f"<?xml version={q}1.0{q} encoding={q}UTF-8{q}?>", f"<osm version={q}0.6{q} generator={q}test{q}>"]
        xy = np.array([[x, y] for _, x, y, _ in self.nodes]) if self.nodes else np.zeros((0, 2))
        ll = self.frame.to_wgs84(xy) if (latlon and self.frame.georeferenced and len(xy)) else None
        for k, (i, x, y, z) in enumerate(self.nodes):
            lat = f"{ll[k, 1]:.11f}" if ll is not None else ""
            lon = f"{ll[k, 0]:.11f}" if ll is not None else ""
            lines.append(f"  <node id={q}{i}{q} lat={q}{lat}{q} lon={q}{lon}{q}>")
            if local:
                if mgrs:
                    lines.append(f"    <tag k={q}mgrs_code{q} v={q}{mgrs}{q}/>")
                lines.append(f"    <tag k={q}local_x{q} v={q}{x:.4f}{q}/>")
                lines.append(f"    <tag k={q}local_y{q} v={q}{y:.4f}{q}/>")
            if ele:
                lines.append(f"    <tag k={q}ele{q} v={q}{z:.3f}{q}/>")
            lines.append("  </node>")
        for i, refs, tags in self.ways:
            lines.append(f"  <way id={q}{i}{q}>")
            lines += [f"    <nd ref={q}{r}{q}/>" for r in refs]
            lines += [f"    <tag k={q}{k}{q} v={q}{v}{q}/>" for k, v in tags.items()]
            lines.append("  </way>")
        for i, members, tags in self.relations:
            lines.append(f"  <relation id={q}{i}{q}>")
            lines += [f"    <member type={q}{t}{q} role={q}{role}{q} ref={q}{r}{q}/>" for t, role, r in members]
            lines += [f"    <tag k={q}{k}{q} v={q}{v}{q}/>" for k, v in tags.items()]
            lines.append("  </relation>")
        lines.append("</osm>")
        path.write_text("\n".join(lines) + "\n", encoding="utf-8")
        return path


def crossing(b: OsmBuilder, shared_reg: bool = False) -> dict[str, int]:
    """A 4-way crossing at the origin: 4 approach lanelets (3.5 m wide) ending 8 m from the centre,
    connector lanelets straight through, a stop line at each approach end referenced by a traffic_sign,
    plus one unreferenced stop line far away. Returns named ids."""
    ids: dict[str, int] = {}
    w = 3.5
    sign = b.way([(0.0, 0.0), (0.0, 1.0)], type="traffic_sign", subtype="stop_sign")
    shared = b.relation([("way", "refers", sign)], type="regulatory_element", subtype="traffic_sign")
    for k, ang in enumerate([0.0, 90.0, 180.0, 270.0]):
        a = np.radians(ang)
        fwd = np.array([np.cos(a), np.sin(a)])
        left = np.array([-fwd[1], fwd[0]])

        def p(s: float, t: float, fwd: np.ndarray = fwd, left: np.ndarray = left) -> tuple[float, float]:
            v = fwd * s + left * t
            return float(v[0]), float(v[1])

        # approach from s=-60 to s=-8 on the right-hand lane (t in [-w, 0])
        lb = b.way([p(-60, 0), p(-8, 0)], type="line_thin", subtype="solid")
        rb = b.way([p(-60, -w), p(-8, -w)], type="road_border")
        stop = b.way_refs([b.way_nodes(lb)[-1], b.way_nodes(rb)[-1]], type="stop_line")
        if shared_reg:
            reg = shared
            next(m for i, m, _ in b.relations if i == shared).append(("way", "ref_line", stop))
        else:
            reg = b.relation(
                [("way", "ref_line", stop), ("way", "refers", sign)], type="regulatory_element", subtype="traffic_sign"
            )
        lt = b.lanelet(lb, rb, (reg,))
        # connector straight through the junction: shares the approach end nodes
        cl = b.way_refs([b.way_nodes(lb)[-1], b.node(*p(8, 0))])
        cr = b.way_refs([b.way_nodes(rb)[-1], b.node(*p(8, -w))])
        con = b.lanelet(cl, cr)
        ids[f"approach{k}"] = lt
        ids[f"stop{k}"] = stop
        ids[f"connector{k}"] = con
        ids[f"reg{k}"] = reg
    ids["far_stop"] = b.way([(500.0, 500.0), (503.5, 500.0)], type="stop_line")
    return ids
