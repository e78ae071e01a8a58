"""Road-network layouts for synthetic towns of six styles (map frame, metres, x east, y north).

A :class:`Network` is a graph of junctions and roads. Roads carry a dense centerline from junction ``a`` to
junction ``b`` and their cross-section (lanes per direction, lane width, median, left-turn pockets, parking).
Junctions on the world's edge are dead ends (``boundary``); interior junctions of degree >= 3 are intersections.
Everything is drawn from one seeded generator, so a seed gives the same town.

Styles: ``grid`` (right angles), ``arterial`` (a grid with multi-lane arterials, medians and turn pockets),
``irregular`` (a sheared lattice with jittered junctions, some bowed roads and T-junctions), ``curved``
(an unsheared lattice whose every interior road bows, so roads meet at 60-120 degrees and each approach, and its
stop line, is turned against the crossing road; four-way crossings kept) and ``suburban`` (an unsheared, unjittered
lattice of straight roads with about a third of the interior roads dropped, so most junctions are T-junctions) and
``realistic`` (a jittered lattice with some bowed roads and T-junctions whose road classes, per lattice line, are
one-way streets, two-lane avenues, some divided, and local roads, with lane widths measured on real maps).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from mapcheck.errors import InputError
from mapcheck.sim.styles import REAL_LANE_W_M, STYLES, inverse_cdf
from mapcheck.typing import FloatArray

BLOCK_EDGE_M = {
    "grid": (90.0, 130.0),
    "irregular": (85.0, 135.0),
    "arterial": (100.0, 150.0),
    "curved": (95.0, 140.0),
    "suburban": (70.0, 110.0),
    "realistic": (80.0, 140.0),
}
LANE_W_M = 3.25
REAL_P_BOW = 0.1  # realistic: share of interior roads bowed, so their approaches meet the crossing road skewed
REAL_CLASSES = (0.45, 0.15)  # realistic: share of lattice lines that are one-way streets, avenues (rest: local)


@dataclass
class Junction:
    """A network node; ``control`` is traffic_light | traffic_sign | none (set by :func:`assign_control`)."""

    id: int
    xy_m: FloatArray
    boundary: bool = False
    control: str = "none"


@dataclass
class Road:
    """A two-way road from junction ``a`` to ``b``; forward lanes drive a->b on the right (right-hand traffic)."""

    id: int
    a: int
    b: int
    centerline_m: FloatArray  # (K, 2) from a to b, dense (<= 4 m spacing)
    n_fwd: int = 1
    n_bwd: int = 1
    lane_w_m: float = LANE_W_M
    median_m: float = 0.0
    pocket_fwd: bool = False  # left-turn pocket for forward traffic at b (needs median_m > 0)
    pocket_bwd: bool = False  # left-turn pocket for backward traffic at a
    parking_right: bool = False  # parking strip beside the outer forward lane
    parking_left: bool = False  # parking strip beside the outer backward lane
    kind: str = "local"  # local | arterial


@dataclass
class Network:
    """Junctions and roads of a town inside [0, size_m]^2."""

    size_m: float
    style: str
    junctions: dict[int, Junction] = field(default_factory=dict)
    roads: list[Road] = field(default_factory=list)

    def degree(self, jid: int) -> int:
        """Number of roads at a junction."""
        return sum((r.a == jid) + (r.b == jid) for r in self.roads)

    def intersections(self) -> list[int]:
        """Interior junctions with three or more roads, sorted."""
        return sorted(j for j, jn in self.junctions.items() if not jn.boundary and self.degree(j) >= 3)


def _lattice_lines(rng: np.random.Generator, size_m: float, lo: float, hi: float) -> FloatArray:
    xs = [float(rng.uniform(-0.9 * hi, -0.2 * hi))]
    while xs[-1] < size_m + 0.5 * hi:
        xs.append(xs[-1] + float(rng.uniform(lo, hi)))
    return np.array(xs)


def _bezier(p0: FloatArray, p2: FloatArray, bow_m: float) -> FloatArray:
    """Quadratic Bezier from p0 to p2 bowed sideways by bow_m at the middle, sampled every <= 3 m."""
    d = p2 - p0
    length = float(np.hypot(*d))
    n = max(2, int(math.ceil(length / 3.0)) + 1)
    t = np.linspace(0.0, 1.0, n)[:, None]
    normal = np.array([-d[1], d[0]]) / max(length, 1e-9)
    p1 = 0.5 * (p0 + p2) + 2.0 * bow_m * normal
    return np.asarray((1 - t) ** 2 * p0 + 2 * (1 - t) * t * p1 + t**2 * p2, dtype=np.float64)


def _clip_to_box(p_in: FloatArray, p_out: FloatArray, size_m: float) -> FloatArray:
    """Where the segment from an inside point to an outside point leaves [0, size]^2."""
    d = p_out - p_in
    ts = []
    for k in range(2):
        if d[k] > 0:
            ts.append((size_m - p_in[k]) / d[k])
        elif d[k] < 0:
            ts.append(-p_in[k] / d[k])
    t = min(ts)
    q = p_in + t * d
    return np.asarray(np.clip(q, 0.0, size_m), dtype=np.float64)


def _arm_angles(net: Network, jid: int) -> list[tuple[float, Road]]:
    """Directions (rad) of the roads leaving a junction, sorted by angle."""
    out = []
    for r in net.roads:
        if r.a == jid:
            d = r.centerline_m[min(3, len(r.centerline_m) - 1)] - r.centerline_m[0]
            out.append((math.atan2(d[1], d[0]), r))
        if r.b == jid:
            d = r.centerline_m[max(-4, -len(r.centerline_m))] - r.centerline_m[-1]
            out.append((math.atan2(d[1], d[0]), r))
    out.sort(key=lambda t: t[0])
    return out


def min_arm_gap_deg(net: Network, jid: int) -> float:
    """Smallest angle between neighbouring roads at a junction, in degrees."""
    angs = [a for a, _ in _arm_angles(net, jid)]
    if len(angs) < 2:
        return 360.0
    gaps = np.diff(np.array(angs + [angs[0] + 2 * math.pi]))
    return float(np.degrees(gaps.min()))


def _connected(net: Network, skip: Road | None = None) -> bool:
    roads = [r for r in net.roads if r is not skip]
    if not roads:
        return True
    adj: dict[int, set[int]] = {}
    for r in roads:
        adj.setdefault(r.a, set()).add(r.b)
        adj.setdefault(r.b, set()).add(r.a)
    start = next(iter(adj))
    seen, stack = {start}, [start]
    while stack:
        for n in adj[stack.pop()]:
            if n not in seen:
                seen.add(n)
                stack.append(n)
    return len(seen) == len(adj)


# long: one seeded sequence of draws per style; splitting it would reorder the draws and change every town
def build_network(seed: int, style: str, size_m: float = 1000.0) -> Network:
    """A town layout of ``style`` inside [0, size_m]^2, deterministic for ``seed``."""
    if style not in STYLES:
        raise InputError(f"unknown world style {style!r}", hint=f"choose one of: {', '.join(STYLES)}")
    if not 120.0 <= size_m <= 5000.0:
        raise InputError(f"world size {size_m} m out of range", hint="use --size between 120 and 5000 m")
    rng = np.random.default_rng([seed, STYLES.index(style)])
    lo, hi = BLOCK_EDGE_M[style]
    if size_m < 400:
        lo, hi = 0.75 * lo, 0.8 * hi
    xs = _lattice_lines(rng, size_m, lo, hi)
    ys = _lattice_lines(rng, size_m, lo, hi)
    shear = (
        math.radians(float(rng.uniform(12.0, 22.0)) * float(rng.choice([-1.0, 1.0]))) if style == "irregular" else 0.0
    )
    jitter = 9.0 if style == "irregular" else (3.0 if style == "realistic" else 0.0)
    nx, ny = len(xs), len(ys)
    pts = np.zeros((nx, ny, 2))
    for i in range(nx):
        for j in range(ny):
            pts[i, j] = (xs[i] + (ys[j] - 0.5 * size_m) * math.tan(shear), ys[j])
    pts += rng.uniform(-jitter, jitter, size=pts.shape)
    margin = 30.0
    inside = np.all((pts >= margin) & (pts <= size_m - margin), axis=2)
    net = Network(size_m=size_m, style=style)
    jid_of: dict[tuple[int, int], int] = {}
    for i in range(nx):
        for j in range(ny):
            if inside[i, j]:
                jid_of[(i, j)] = len(net.junctions) + 1
                net.junctions[jid_of[(i, j)]] = Junction(jid_of[(i, j)], pts[i, j].copy())
    arterial_rows = {j for j in range(ny) if style == "arterial" and j % 3 == 1}
    arterial_cols = {i for i in range(nx) if style == "arterial" and i % 4 == 2}
    lanes_row = {j: int(rng.integers(2, 4)) for j in arterial_rows}
    lanes_col = {i: int(rng.integers(2, 4)) for i in arterial_cols}
    two_lane_rows = {j for j in range(ny) if style == "grid" and rng.random() < 0.2}
    classes = _road_classes(rng, nx, ny) if style == "realistic" else {}
    for i in range(nx):
        for j in range(ny):
            for di, dj in ((1, 0), (0, 1)):
                i2, j2 = i + di, j + dj
                if i2 >= nx or j2 >= ny or not (inside[i, j] or inside[i2, j2]):
                    continue
                p, q = pts[i, j], pts[i2, j2]
                if inside[i, j] and inside[i2, j2]:
                    a, b = jid_of[(i, j)], jid_of[(i2, j2)]
                elif inside[i, j]:
                    a = jid_of[(i, j)]
                    q = _clip_to_box(p, q, size_m)
                    b = len(net.junctions) + 1
                    net.junctions[b] = Junction(b, q, boundary=True)
                else:
                    b = jid_of[(i2, j2)]
                    p = _clip_to_box(q, p, size_m)
                    a = len(net.junctions) + 1
                    net.junctions[a] = Junction(a, p, boundary=True)
                bow = 0.0
                if style == "irregular" and inside[i, j] and inside[i2, j2] and rng.random() < 0.5:
                    bow = float(rng.uniform(-0.1, 0.1)) * float(np.hypot(*(q - p)))
                elif style == "curved" and inside[i, j] and inside[i2, j2]:
                    bow = float(rng.uniform(0.04, 0.09) * rng.choice([-1.0, 1.0])) * float(np.hypot(*(q - p)))
                elif style == "realistic" and inside[i, j] and inside[i2, j2] and rng.random() < REAL_P_BOW:
                    bow = float(rng.uniform(0.04, 0.1) * rng.choice([-1.0, 1.0])) * float(np.hypot(*(q - p)))
                road = Road(len(net.roads) + 1, a, b, _bezier(p, q, bow))
                horizontal = dj == 0
                if horizontal and j in arterial_rows:
                    road.n_fwd = road.n_bwd = lanes_row[j]
                    road.kind = "arterial"
                elif not horizontal and i in arterial_cols:
                    road.n_fwd = road.n_bwd = lanes_col[i]
                    road.kind = "arterial"
                elif horizontal and j in two_lane_rows:
                    road.n_fwd = road.n_bwd = 2
                if road.kind == "arterial":
                    road.median_m = LANE_W_M
                if classes:
                    road.n_fwd, road.n_bwd, road.median_m, road.lane_w_m = classes[(horizontal, j if horizontal else i)]
                    road.kind = "arterial" if road.n_fwd >= 2 and road.n_bwd >= 2 else "local"
                if road.kind == "local" and rng.random() < 0.35:
                    road.parking_right = bool(rng.random() < 0.7)
                    road.parking_left = bool(rng.random() < 0.7)
                net.roads.append(road)
    if style == "irregular":
        _make_irregular(net, rng)
    if style == "curved":
        _straighten_sharp(net)
    if style == "suburban":
        _drop_roads(net, rng, 0.35)
        _renumber(net)
    if style == "realistic":
        _drop_roads(net, rng, 0.15)
        _straighten_sharp(net)
        _renumber(net)
        _keep_routable(net)
    for r in net.roads:
        if r.median_m > 0 and style != "realistic":
            r.pocket_fwd = not net.junctions[r.b].boundary and net.degree(r.b) >= 4
            r.pocket_bwd = not net.junctions[r.a].boundary and net.degree(r.a) >= 4
    assign_control(net, rng)
    return net


def _drop_roads(net: Network, rng: np.random.Generator, p_drop: float) -> None:
    """Remove interior roads with probability ``p_drop`` where both ends keep >= 3 arms and the town stays connected.

    Each removal turns its two four-way crossings into T-junctions. Ids stay as they are (``_renumber`` after).
    """
    for road in list(net.roads):
        ja, jb = net.junctions[road.a], net.junctions[road.b]
        if ja.boundary or jb.boundary or rng.random() > p_drop:
            continue
        if net.degree(road.a) >= 4 and net.degree(road.b) >= 4 and _connected(net, skip=road):
            net.roads.remove(road)


def _renumber(net: Network) -> None:
    """Road ids 1..n in list order; junctions no road uses are deleted."""
    for i, r in enumerate(net.roads):
        r.id = i + 1
    used = {r.a for r in net.roads} | {r.b for r in net.roads}
    for jid in list(net.junctions):
        if jid not in used:
            del net.junctions[jid]


def _make_irregular(net: Network, rng: np.random.Generator) -> None:
    """Drop roads to make T-junctions and straighten bows where neighbouring roads meet under 60 degrees."""
    _drop_roads(net, rng, 0.22)
    _straighten_sharp(net)
    for jid in net.intersections():
        if min_arm_gap_deg(net, jid) < 60.0:
            arms = _arm_angles(net, jid)
            for _, r in arms:
                if net.degree(jid) > 3 and _connected(net, skip=r) and net.degree(r.a if r.b == jid else r.b) > 3:
                    net.roads.remove(r)
                    if min_arm_gap_deg(net, jid) >= 60.0:
                        break
    _renumber(net)


def _straighten_sharp(net: Network) -> None:
    """Straighten every road at a junction where neighbouring roads meet under 60 degrees."""
    for jid in net.intersections():
        if min_arm_gap_deg(net, jid) < 60.0:
            for _, r in _arm_angles(net, jid):
                pa, pb = net.junctions[r.a].xy_m, net.junctions[r.b].xy_m
                r.centerline_m = _bezier(pa, pb, 0.0)


def assign_control(net: Network, rng: np.random.Generator) -> None:
    """Traffic lights, all-way stop signs or no control per intersection; at least one uncontrolled."""
    ids = net.intersections()
    for jid in ids:
        arterial = any(r.kind == "arterial" for _, r in _arm_angles(net, jid))
        u = rng.random()
        if arterial:
            net.junctions[jid].control = "traffic_light" if u < 0.85 else "none"
        else:
            net.junctions[jid].control = "none" if u < 0.3 else ("traffic_sign" if u < 0.65 else "traffic_light")
    if len(ids) >= 2:
        if all(net.junctions[j].control != "none" for j in ids):
            net.junctions[ids[int(rng.integers(len(ids)))]].control = "none"
        if all(net.junctions[j].control == "none" for j in ids):
            net.junctions[ids[int(rng.integers(len(ids)))]].control = "traffic_sign"
    elif ids:
        net.junctions[ids[0]].control = "traffic_sign"


def _road_classes(rng: np.random.Generator, nx: int, ny: int) -> dict[tuple[bool, int], tuple[int, int, float, float]]:
    """Realistic towns, per lattice line (horizontal, index): lanes forward and backward, median, lane width.

    One-way streets have 1-3 lanes (one direction, drawn per line), avenues 2-3 per direction, half of them
    divided by a 2.5-5 m median; local roads one lane each way.
    """
    out: dict[tuple[bool, int], tuple[int, int, float, float]] = {}
    for key in [(True, j) for j in range(ny)] + [(False, i) for i in range(nx)]:
        u, width = float(rng.random()), inverse_cdf(float(rng.random()), REAL_LANE_W_M)
        if u < REAL_CLASSES[0]:
            n = 1 if rng.random() < 0.65 else (2 if rng.random() < 0.78 else 3)
            out[key] = (n, 0, 0.0, width) if rng.random() < 0.5 else (0, n, 0.0, width)
        elif u < sum(REAL_CLASSES):
            n = 2 if rng.random() < 0.8 else 3
            out[key] = (n, n, float(rng.uniform(2.5, 5.0)) if rng.random() < 0.5 else 0.0, width)
        else:
            out[key] = (1, 1, 0.0, width)
    return out


def _routable(net: Network) -> bool:
    """True when no lane is stranded at an interior junction and the interior junctions are strongly connected.

    Stranded: a road's lanes enter (leave) a junction where no other road's lanes leave (enter) it.
    """
    ins: dict[int, set[int]] = {}
    outs: dict[int, set[int]] = {}
    succ: dict[int, set[int]] = {}
    pred: dict[int, set[int]] = {}
    for r in net.roads:
        for n, u, v in ((r.n_fwd, r.a, r.b), (r.n_bwd, r.b, r.a)):
            if n:
                outs.setdefault(u, set()).add(r.id)
                ins.setdefault(v, set()).add(r.id)
                succ.setdefault(u, set()).add(v)
                pred.setdefault(v, set()).add(u)
    interior = sorted(j for j, jn in net.junctions.items() if not jn.boundary)
    for j in interior:
        i_j, o_j = ins.get(j, set()), outs.get(j, set())
        if any(not (o_j - {r}) for r in i_j) or any(not (i_j - {r}) for r in o_j):
            return False
    inner = set(interior)
    for adj in (succ, pred):
        seen, stack = {interior[0]}, [interior[0]]
        while stack:
            for n in adj.get(stack.pop(), set()) & inner:
                if n not in seen:
                    seen.add(n)
                    stack.append(n)
        if seen != inner:
            return False
    return True


def _keep_routable(net: Network) -> None:
    """Make one-way roads two-way again, in road order, where they would strand a lane or split the town."""
    one_way = [r for r in net.roads if not (r.n_fwd and r.n_bwd)]
    wanted = {r.id: (r.n_fwd, r.n_bwd) for r in one_way}
    for r in one_way:
        r.n_fwd = r.n_bwd = max(r.n_fwd, r.n_bwd)
    if not any(not jn.boundary for jn in net.junctions.values()):
        return
    for r in one_way:
        both = r.n_fwd
        r.n_fwd, r.n_bwd = wanted[r.id]
        if not _routable(net):
            r.n_fwd = r.n_bwd = both
