"""Group stop lines into intersections with stable ids.

Rule (documented in docs/formats.md): two stop lines belong to the same intersection when the lanelets that
follow the lanelets they stop (the junction's connector lanelets) share a lanelet, touch or cross. Stop lines
the topology cannot place (no stopped lanelet, or no successors) join the nearest stop line within
``merge_m`` (default 25 m) of their midpoint, else form their own intersection. An intersection's id is
``int-<smallest stop line id>``: the same map always gives the same ids.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mapcheck.hdmap import planar
from mapcheck.hdmap.model import Intersection, Lanelet, StopLine
from mapcheck.typing import FloatArray


class _UnionFind:
    def __init__(self, items: list[int]) -> None:
        self.parent = {i: i for i in items}

    def find(self, a: int) -> int:
        while self.parent[a] != a:
            self.parent[a] = self.parent[self.parent[a]]
            a = self.parent[a]
        return a

    def union(self, a: int, b: int) -> None:
        ra, rb = self.find(a), self.find(b)
        if ra != rb:
            self.parent[max(ra, rb)] = min(ra, rb)


DEFAULT_MERGE_M = 25.0  # config [map] intersection_merge_m


def group_intersections(
    stop_lines: dict[int, StopLine], lanelets: dict[int, Lanelet], merge_m: float = DEFAULT_MERGE_M
) -> tuple[dict[str, Intersection], dict[int, StopLine]]:
    """Intersections and the stop lines with ``intersection_id`` set."""
    ids = sorted(stop_lines)
    uf = _UnionFind(ids)
    junction: dict[int, set[int]] = {}
    for sid in ids:
        nxt: set[int] = set()
        for lt in stop_lines[sid].lanelet_ids:
            nxt.update(lanelets[lt].successors if lt in lanelets else ())
        junction[sid] = nxt
    # Topology: connector lanelets shared, touching or crossing.
    placed = [s for s in ids if junction[s]]
    geoms: list[FloatArray] = []
    owner: list[int] = []
    for sid in placed:
        for lt in sorted(junction[sid]):
            geoms.append(lanelets[lt].centerline_m)
            owner.append(sid)
    for i, j in sorted(planar.intersecting_pairs(geoms, owner)):
        uf.union(owner[i], owner[j])
    # Spatial fallback for the rest.
    if ids:
        mids = np.array([stop_lines[s].midpoint_m for s in ids])
        unplaced = [i for i, s in enumerate(ids) if not junction[s]]
        for i in unplaced:
            d = np.linalg.norm(mids - mids[i], axis=1)
            d[i] = np.inf
            j = int(np.argmin(d)) if len(d) > 1 else -1
            if j >= 0 and d[j] <= merge_m:
                uf.union(ids[i], ids[j])
    groups: dict[int, list[int]] = {}
    for sid in ids:
        groups.setdefault(uf.find(sid), []).append(sid)
    intersections: dict[str, Intersection] = {}
    out = dict(stop_lines)
    for members in groups.values():
        members.sort()
        iid = f"int-{members[0]}"
        lts = sorted(
            {lt for s in members for lt in stop_lines[s].lanelet_ids} | {lt for s in members for lt in junction[s]}
        )
        center = np.mean([stop_lines[s].midpoint_m for s in members], axis=0)
        intersections[iid] = Intersection(iid, tuple(members), tuple(lts), center)
        for s in members:
            out[s] = dataclasses.replace(stop_lines[s], intersection_id=iid)
    return dict(sorted(intersections.items())), out
