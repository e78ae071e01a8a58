"""How the streets of a real map are painted: conventions by country, wear, one paint for stacked map lines.

Worlds around real maps (``from_map.py``) must look like the place, not like a generated town:
- stop-line width and zebra stripes follow the country's road-marking rules (``PAINT_RULES``);
- stop-line wear follows real streets (most lines fresh or worn, a few faded: ``street_visibilities``), not the
  towns' rule that makes a quarter nearly invisible;
- where a map draws one painted line as several map lines (per-lane lines touching end to end, or stacked
  near-duplicates 0.7-1.5 m apart), the street has one paint: touching lines share wear and width, and of a
  stacked pair only one is painted (``paint_groups``);
- lane boundaries inside junctions are not painted (``junction_lanelets``): maps tag them ``line_thin`` solid,
  streets leave them blank.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from shapely.geometry import LineString
from shapely.strtree import STRtree

from mapcheck.hdmap import HDMap
from mapcheck.sim.disjoint import DisjointSets
from mapcheck.sim.lanes import centerline_crossings
from mapcheck.typing import FloatArray

TOUCH_M = 0.5  # end points this close: one line continued (as detect/painted.py)
STACK_M = 1.5  # parallel lines this close (perpendicular offset) that overlap: one painted line
PARALLEL_DEG = 10.0


@dataclass(frozen=True)
class PaintRule:
    """A country's stop-line width range and zebra stripe (on, off) lengths, metres."""

    stop_width_m: tuple[float, float]
    zebra_m: tuple[float, float]


PAINT_RULES: dict[str, PaintRule] = {
    "JP": PaintRule((0.40, 0.45), (0.45, 0.45)),  # Japan: stop line 0.3-0.45 m, crossing stripes 0.45 m
    "EU": PaintRule((0.45, 0.55), (0.50, 0.50)),  # Germany / Estonia: Haltlinie 0.5 m, zebra 0.5 m
    "NA": PaintRule((0.30, 0.60), (0.60, 0.60)),  # Canada / US: 12-24 in stop bars, continental crossings
    "generic": PaintRule((0.30, 0.50), (0.50, 0.50)),
}


def country_of(lat: float | None, lon: float | None) -> str:
    """The marking convention of a place: JP, NA, EU or generic (no usable origin)."""
    if lat is None or lon is None or (abs(lat) < 1e-6 and abs(lon) < 1e-6):
        return "generic"
    if 24.0 <= lat <= 46.0 and 122.0 <= lon <= 154.0:
        return "JP"
    if 15.0 <= lat <= 72.0 and -170.0 <= lon <= -50.0:
        return "NA"
    if 34.0 <= lat <= 72.0 and -25.0 <= lon <= 45.0:
        return "EU"
    return "generic"


def street_visibilities(n: int, rng: np.random.Generator) -> FloatArray:
    """Paint visibility per painted line as on real streets: 80 % fresh, 15 % worn, 5 % faded."""
    u = rng.random(n)
    fresh, worn, faded = rng.uniform(0.7, 1.0, n), rng.uniform(0.4, 0.7, n), rng.uniform(0.15, 0.4, n)
    return np.asarray(np.where(u < 0.80, fresh, np.where(u < 0.95, worn, faded)), dtype=np.float64)


def _direction(xy: FloatArray) -> FloatArray:
    d = xy[-1] - xy[0]
    return np.asarray(d / max(float(np.hypot(*d)), 1e-9), dtype=np.float64)


def _parallel(a: FloatArray, b: FloatArray) -> bool:
    return abs(float(np.dot(_direction(a), _direction(b)))) >= math.cos(math.radians(PARALLEL_DEG))


def touching(a: FloatArray, b: FloatArray) -> bool:
    """Collinear lines continued end to end (per-lane lines of one painted line)."""
    ends = np.linalg.norm(a[[0, -1], None, :] - b[None, [0, -1], :], axis=2)
    return bool(ends.min() <= TOUCH_M) and _parallel(a, b)


def _side_by_side(a: FloatArray, b: FloatArray) -> tuple[float, float, float]:
    """``b`` beside ``a``: midpoint distance across ``a``, overlap along ``a``, the shorter's extent (m)."""
    d = _direction(a)
    n = np.array([-d[1], d[0]])
    off = abs(float(np.dot(0.5 * (b[0] + b[-1]) - 0.5 * (a[0] + a[-1]), n)))
    sa, sb = sorted(float(np.dot(p, d)) for p in a[[0, -1]]), sorted(float(np.dot(p, d)) for p in b[[0, -1]])
    return off, min(sa[1], sb[1]) - max(sa[0], sb[0]), min(sa[1] - sa[0], sb[1] - sb[0])


def stacked(a: FloatArray, b: FloatArray) -> bool:
    """Parallel near-duplicates: within ``STACK_M`` across and overlapping along half the shorter one."""
    if not _parallel(a, b):
        return False
    off, overlap, shorter = _side_by_side(a, b)
    return off <= STACK_M and overlap >= 0.5 * shorter


def paint_groups(lines: list[tuple[int, FloatArray]]) -> tuple[list[list[int]], set[int]]:
    """Painted lines of a map's stop lines: groups of ids (touching or stacked) and the ids left unpainted.

    Ids are those of ``lines``; of each stacked pair the later id (in ``lines`` order) is not painted.
    """
    sets = DisjointSets(len(lines))
    unpainted: set[int] = set()
    if lines:
        geoms = [LineString(xy) for _, xy in lines]
        tree = STRtree(geoms)
        for i, g in enumerate(geoms):
            for j in sorted(int(k) for k in tree.query(g.buffer(STACK_M))):
                if j <= i:
                    continue
                a, b = lines[i][1], lines[j][1]
                is_stack = stacked(a, b)
                if is_stack or touching(a, b):
                    sets.join(i, j)
                    if is_stack and lines[i][0] not in unpainted:
                        unpainted.add(lines[j][0])
    return [[lines[i][0] for i in g] for g in sets.groups()], unpainted


def junction_lanelets(hd: HDMap) -> set[int]:
    """Road lanelets inside junctions: past a stop line and turning, crossing another path, or short."""
    road = {lid: lt for lid, lt in hd.lanelets.items() if lt.is_road}
    crossing = set(centerline_crossings({lid: lt.centerline_m for lid, lt in road.items()}))
    stop_lanelets = {lid for sl in hd.stop_line_list() for lid in sl.lanelet_ids}
    out = set()
    for lid in stop_lanelets:
        lt = hd.lanelets.get(lid)
        for s in lt.successors if lt is not None else ():
            nxt = road.get(s)
            if nxt is None or s in stop_lanelets:
                continue
            length = float(np.sum(np.hypot(*np.diff(nxt.centerline_m, axis=0).T)))
            if "turn_direction" in nxt.tags or s in crossing or length < 40.0:
                out.add(s)
    return out


def unpainted_ways(hd: HDMap) -> set[int]:
    """Line ways that bound only junction lanelets (streets leave them blank)."""
    inside = junction_lanelets(hd)
    users: dict[int, set[int]] = {}
    for lid, lt in hd.lanelets.items():
        for w in (lt.left_id, lt.right_id):
            users.setdefault(w, set()).add(lid)
    return {w for w, lids in users.items() if lids and lids <= inside}


@dataclass(frozen=True)
class Crossing:
    """A zebra between two edge ways of a crossing: centre line across the road and its width along the road."""

    edge_ids: tuple[int, int]
    xy_m: FloatArray  # (2, 2) walking direction, from one kerb to the other
    width_m: float


def crossing_edges(ways: list[tuple[int, FloatArray]]) -> tuple[list[Crossing], list[int]]:
    """Pair a map's pedestrian_marking ways into crossings (two parallel edges 1.5-8 m apart that overlap).

    Maps drawn in JOSM or Vector Map Builder give a crossing as its two edge lines; painted alone, each edge
    would look like a stop line across the lane. Returns the crossings (nearest partners first) and the ids
    left unpaired.
    """
    chords = [(wid, np.asarray(xy, dtype=np.float64)[[0, -1]]) for wid, xy in ways if len(xy) >= 2]
    cands: list[tuple[float, int, int]] = []
    for i, (_, a) in enumerate(chords):
        for j in range(i + 1, len(chords)):
            b = chords[j][1]
            if not _parallel(a, b):
                continue
            off, overlap, shorter = _side_by_side(a, b)
            if 1.5 <= off <= 8.0 and overlap >= 0.5 * shorter:
                cands.append((off, i, j))
    used: set[int] = set()
    out = []
    for off, i, j in sorted(cands):
        if i in used or j in used:
            continue
        used |= {i, j}
        a, b = chords[i][1], chords[j][1]
        if float(np.dot(_direction(a), _direction(b))) < 0:
            b = b[::-1]
        out.append(Crossing((chords[i][0], chords[j][0]), 0.5 * (a + b), off))
    return out, [chords[k][0] for k in range(len(chords)) if k not in used]


def ring_stripe(xy_m: FloatArray) -> tuple[FloatArray, float] | None:
    """A closed pedestrian_marking ring (one zebra stripe as an area) as its centre line and width, else None."""
    xy = np.asarray(xy_m, dtype=np.float64)
    if len(xy) < 4 or float(np.hypot(*(xy[-1] - xy[0]))) > 0.1:
        return None
    xy = xy[:-1]  # the closing vertex repeats the first
    c = xy.mean(axis=0)
    _, _, vt = np.linalg.svd(xy - c, full_matrices=False)
    along, across = (xy - c) @ vt[0], (xy - c) @ vt[1]
    line = np.array([c + along.min() * vt[0], c + along.max() * vt[0]])
    return line, float(across.max() - across.min())
