"""Where a stale map may carry a stop line the world lacks: approaches of uncontrolled junctions.

Lanelet direction is taken from geometry (the left bound lies left of the direction of travel, as Lanelet2
itself orients lanelets), and successors are recounted from it, so the choice does not depend on how a reader
orients bounds that are shared by lanes of opposite direction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import LineString

from mapcheck.hdmap import HDMap, Lanelet
from mapcheck.hdmap.model import _resample
from mapcheck.sim.disjoint import DisjointSets
from mapcheck.typing import FloatArray

_CONTROL_SUBTYPES = {"traffic_light", "traffic_sign", "right_of_way", "all_way_stop", "stop_line"}
MIN_GAP_TO_STOP_LINE_M = 3.0


@dataclass(frozen=True)
class Approach:
    """A lanelet's exit edge in its driving direction."""

    lanelet_id: int
    left_end_m: FloatArray
    right_end_m: FloatArray
    heading_rad: float


def oriented_bounds(lt: Lanelet) -> tuple[FloatArray, FloatArray]:
    """(left, right) bounds ordered along the direction of travel (left bound on the left)."""
    left, right = lt.left_m, lt.right_m
    if np.linalg.norm(left[0] - right[0]) + np.linalg.norm(left[-1] - right[-1]) > np.linalg.norm(
        left[0] - right[-1]
    ) + np.linalg.norm(left[-1] - right[0]):
        right = right[::-1]
    n = max(len(left), len(right), 2)
    c = 0.5 * (_resample(left, n) + _resample(right, n))
    d = c[-1] - c[0]
    side = left.mean(axis=0) - right.mean(axis=0)
    if float(d[0] * side[1] - d[1] * side[0]) < 0:  # the left bound is on the right: travel the other way
        left, right = left[::-1], right[::-1]
    return left, right


def _approaches(hdmap: HDMap) -> tuple[dict[int, Approach], dict[int, int]]:
    apps: dict[int, Approach] = {}
    starts: dict[tuple[int, int], list[FloatArray]] = {}
    for lid, lt in hdmap.lanelets.items():
        left, right = oriented_bounds(lt)
        d = 0.5 * (left[-1] + right[-1]) - 0.5 * (left[-2] + right[-2]) if min(len(left), len(right)) >= 2 else None
        if d is None or not np.any(d):
            d = 0.5 * (left[-1] + right[-1]) - 0.5 * (left[0] + right[0])
        apps[lid] = Approach(lid, left[-1], right[-1], math.atan2(float(d[1]), float(d[0])))
        mid = 0.5 * (left[0] + right[0])
        starts.setdefault((int(mid[0] // 0.5), int(mid[1] // 0.5)), []).append(np.concatenate([left[0], right[0]]))
    succ: dict[int, int] = {}
    for lid, a in apps.items():
        end = np.concatenate([a.left_end_m, a.right_end_m])
        mid = 0.5 * (a.left_end_m + a.right_end_m)
        kx, ky = int(mid[0] // 0.5), int(mid[1] // 0.5)
        succ[lid] = sum(
            1
            for dx in (-1, 0, 1)
            for dy in (-1, 0, 1)
            for s in starts.get((kx + dx, ky + dy), [])
            if np.abs(s - end).max() < 0.1
        )
    return apps, succ


def added_candidates(hdmap: HDMap) -> list[list[Approach]]:
    """Groups of side-by-side approach lanelets (same direction, touching exit edges), sorted by id.

    Candidates are road lanelets that no stop line or signal controls and that enter a junction (two or more
    successors; else any successor).
    """
    controlled_regs = {
        r.id for r in hdmap.regulatory_elements.values() if r.subtype in _CONTROL_SUBTYPES or r.refs("ref_line")
    }
    lines = [LineString(s.xy_m) for s in hdmap.stop_lines.values()]
    tree = shapely.STRtree(lines) if lines else None
    apps, succ = _approaches(hdmap)

    def free(lid: int) -> bool:
        lt = hdmap.lanelets[lid]
        if not lt.is_road or lt.tags.get("subtype", "road") not in ("road", "lane"):
            return False
        if set(lt.regulatory_element_ids) & controlled_regs:
            return False
        a = apps[lid]
        if float(np.linalg.norm(a.left_end_m - a.right_end_m)) < 2.0 or lt.length_m < 8.0:
            return False
        if tree is not None:
            mid = shapely.points(0.5 * (a.left_end_m + a.right_end_m))
            if len(tree.query(mid, predicate="dwithin", distance=MIN_GAP_TO_STOP_LINE_M)):
                return False
        return True

    for min_succ in (2, 1):
        cands = sorted(i for i in hdmap.lanelets if succ[i] >= min_succ and free(i))
        if cands:
            return _group([apps[i] for i in cands])
    return []


def _group(cands: list[Approach]) -> list[list[Approach]]:
    sets = DisjointSets(len(cands))
    for i, a in enumerate(cands):
        for j in range(i + 1, len(cands)):
            b = cands[j]
            if abs(math.remainder(a.heading_rad - b.heading_rad, 2 * math.pi)) > math.radians(20):
                continue
            touch = min(
                float(np.linalg.norm(a.right_end_m - b.left_end_m)), float(np.linalg.norm(a.left_end_m - b.right_end_m))
            )
            if touch < 0.05:
                sets.join(j, i)
    groups = [[cands[i] for i in g] for g in sets.groups()]
    return sorted((sorted(g, key=lambda a: a.lanelet_id) for g in groups), key=lambda g: g[0].lanelet_id)
