"""Lane-level traffic: vehicles and pedestrians on the lane graph, stop-line rules and car following.

Vehicles (and the ego) follow lanelet centerlines (``mapcheck.sim.lanes``) with the Intelligent Driver Model: a
free-road term towards a curvature-limited speed, a follower term behind the leader on the same lanelet chain,
and a stationary virtual leader at every stop line that binds them: at a stop sign a full stop
(``stop_dwell_s``) then a first-come first-served release when the intersection's through lanelets are clear; at
a traffic light the intersection's light cycle (``LaneGraph.light_state``). Uncontrolled intersections are driven
through. Pedestrians walk crosswalk paths back and forth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from mapcheck.sim.lanes import PATH_STEP_M, LaneGraph, LanePath, StopControl
from mapcheck.typing import FloatArray

__all__ = [
    "PATH_STEP_M",
    "VEHICLE_KINDS",
    "LaneGraph",
    "LanePath",
    "Pedestrian",
    "StopControl",
    "TrafficSim",
    "Vehicle",
]



STUCK_S = 30.0  # a vehicle standing this long, not at a red light, leaves (deadlocks and jams clear)
SIGN_PATIENCE_S = 8.0  # at a stop sign, wait at most this long for the whole junction to clear
PED_WAIT_S = (8.0, 40.0)  # a pedestrian waits this long at the kerb before crossing again


@dataclass
class Vehicle:
    """A lane-following vehicle (the ego is one too); ``s_m`` is its centre's arc length along ``path``."""

    id: int
    path: LanePath
    s_m: float
    v_mps: float
    label: int = 1  # TrackedObjects.LABELS: car
    length_m: float = 4.6
    width_m: float = 1.9
    height_m: float = 1.5
    v_max_mps: float = 13.0
    a_max: float = 1.5
    b_comf: float = 2.0
    b_max: float = 4.0
    headway_s: float = 1.3
    gap_m: float = 2.0
    accel_mps2: float = 0.0
    next_stop: int = 0  # index into path.stops of the next line to obey
    stopped_since_s: float = math.nan
    ready_since_s: float = math.nan  # stop-sign dwell finished, waiting for the intersection
    released: bool = False  # may cross the pending stop line
    rng_dwell_s: float = 1.5
    still_since_s: float = math.nan  # standing (v < 0.2 m/s) since; NaN while moving

    @property
    def front_s_m(self) -> float:
        """Arc length of the front bumper."""
        return self.s_m + 0.5 * self.length_m

    def stop_accel(self, dist_m: float) -> float:
        """Acceleration bound for stopping ``dist_m`` ahead.

        None (inf) until braking at a constant rate must start (0.8 of the comfortable rate), then exactly that
        rate, so the vehicle halts at the point; holds still there.
        """
        if dist_m <= 0.05:
            return -self.b_max if self.v_mps > 0 else 0.0
        b_req = self.v_mps**2 / (2 * dist_m)
        return -b_req if b_req >= 0.8 * self.b_comf else math.inf

    def idm(self, v0: float, gap_m: float, dv: float) -> float:
        """IDM acceleration towards ``v0`` behind something ``gap_m`` ahead closing at ``dv``."""
        free = 1.0 - (self.v_mps / max(v0, 0.1)) ** 4
        if not math.isfinite(gap_m):
            return self.a_max * free
        s_star = self.gap_m + max(0.0, self.v_mps * self.headway_s + self.v_mps * dv / (2 * math.sqrt(
            self.a_max * self.b_comf)))
        return self.a_max * (free - (s_star / max(gap_m, 0.1)) ** 2)


@dataclass
class Pedestrian:
    """A pedestrian walking a polyline back and forth with pauses at its ends."""

    id: int
    path_xy: FloatArray
    s_m: float
    speed_mps: float
    direction: int = 1
    pause_until_s: float = 0.0
    cum_m: FloatArray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self) -> None:
        self.cum_m = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(self.path_xy, axis=0), axis=1))])

    def pose(self) -> tuple[float, float, float]:
        """(x, y, yaw) now; yaw along the walking direction."""
        s = min(max(self.s_m, 0.0), float(self.cum_m[-1]))
        x = float(np.interp(s, self.cum_m, self.path_xy[:, 0]))
        y = float(np.interp(s, self.cum_m, self.path_xy[:, 1]))
        i = int(np.clip(np.searchsorted(self.cum_m, s, side="right") - 1, 0, len(self.path_xy) - 2))
        d = (self.path_xy[i + 1] - self.path_xy[i]) * self.direction
        return x, y, math.atan2(float(d[1]), float(d[0]))

    def velocity(self, t_s: float) -> tuple[float, float]:
        """Map-frame velocity (m/s)."""
        if t_s < self.pause_until_s:
            return 0.0, 0.0
        _, _, yaw = self.pose()
        return self.speed_mps * math.cos(yaw), self.speed_mps * math.sin(yaw)

    def step(self, t_s: float, dt: float, rng: np.random.Generator) -> None:
        """Walk; at an end wait ``PED_WAIT_S`` (for the crossing's turn) and turn around."""
        if t_s < self.pause_until_s:
            return
        self.s_m += self.direction * self.speed_mps * dt
        end = float(self.cum_m[-1])
        if self.s_m >= end or self.s_m <= 0.0:
            self.s_m = min(max(self.s_m, 0.0), end)
            self.direction *= -1
            self.pause_until_s = t_s + float(rng.uniform(*PED_WAIT_S))


# (label, length, width, height, share) of the vehicle mix
VEHICLE_KINDS: tuple[tuple[int, float, float, float, float], ...] = (
    (1, 4.6, 1.9, 1.5, 0.8),
    (2, 8.0, 2.5, 3.2, 0.12),
    (3, 12.0, 2.55, 3.2, 0.08),
)


class TrafficSim:
    """All lane agents (traffic and, when attached, the ego) and pedestrians, stepped together.

    Traffic lives around the ego: vehicles that drift beyond ``despawn_m`` or leave the network reappear on a
    lanelet ``spawn_min_m``..``spawn_max_m`` away, so density near the sensors stays steady in any town size.
    """

    def __init__(self, graph: LaneGraph, rng: np.random.Generator, pedestrian_paths: list[FloatArray] | None = None,
                 n_vehicles: int = 12, n_pedestrians: int = 8, spawn_min_m: float = 15.0, spawn_max_m: float = 160.0,
                 despawn_m: float = 220.0) -> None:
        self.graph = graph
        self.rng = rng
        self.n_vehicles = n_vehicles
        self.n_pedestrians = n_pedestrians
        self.spawn_min_m, self.spawn_max_m, self.despawn_m = spawn_min_m, spawn_max_m, despawn_m
        self.vehicles: list[Vehicle] = []
        self.pedestrians: list[Pedestrian] = []
        self.ego: Vehicle | None = None
        self.ped_paths = [np.asarray(p, dtype=np.float64) for p in (pedestrian_paths or []) if len(p) >= 2]
        self._next_id = 1
        self._starts = {lid: c[0] for lid, c in graph.centerlines.items()}
        self._lids = sorted(graph.centerlines)
        self._occ: dict[int, list[tuple[float, Vehicle]]] = {}
        self._ped_xy = np.zeros((0, 2))

    # -- population -------------------------------------------------------------------------------------------
    def populate(self, center_xy: FloatArray, initial: bool = True) -> None:
        """Top up vehicles and pedestrians around ``center_xy`` (at random arc lengths when ``initial``)."""
        tries = 0
        while len(self.vehicles) < self.n_vehicles and tries < 20 * self.n_vehicles and self._lids:
            tries += 1
            lid = self._lids[int(self.rng.integers(len(self._lids)))]
            c = self.graph.centerlines[lid]
            s0 = float(self.rng.uniform(0, self.graph.lengths[lid])) if initial else 0.0
            p = c[min(int(s0 / PATH_STEP_M), len(c) - 1)]
            d = float(np.hypot(*(p - center_xy)))
            if not self.spawn_min_m <= d <= self.spawn_max_m or not self._clear(p, 12.0):
                continue
            label, length, width, height, _ = VEHICLE_KINDS[self._kind()]
            v = Vehicle(self._new_id(), LanePath(self.graph, lid), s0, float(self.rng.uniform(4.0, 10.0)), label,
                        length, width, height, v_max_mps=float(self.rng.uniform(10.0, 14.0)),
                        rng_dwell_s=float(self.rng.uniform(1.0, 2.0)))
            self._extend(v, 120.0)
            self.vehicles.append(v)
        near = [p for p in self.ped_paths if float(np.min(np.hypot(*(p - center_xy).T))) < self.spawn_max_m]
        tries = 0
        while len(self.pedestrians) < self.n_pedestrians and near and tries < 10 * self.n_pedestrians:
            tries += 1
            path = near[int(self.rng.integers(len(near)))]
            ped = Pedestrian(self._new_id(), path, 0.0, float(self.rng.uniform(1.1, 1.6)))
            ped.s_m = float(self.rng.uniform(0.0, ped.cum_m[-1]))
            ped.direction = 1 if self.rng.random() < 0.5 else -1
            self.pedestrians.append(ped)

    def _kind(self) -> int:
        shares = np.array([k[4] for k in VEHICLE_KINDS])
        return int(np.searchsorted(np.cumsum(shares) / shares.sum(), self.rng.random()))

    def _new_id(self) -> int:
        self._next_id += 1
        return self._next_id - 1

    def _clear(self, p: FloatArray, radius_m: float) -> bool:
        for v in self._all():
            x, y, _ = v.path.pose_at(v.s_m)
            if math.hypot(x - p[0], y - p[1]) < radius_m:
                return False
        return True

    def _all(self) -> list[Vehicle]:
        return self.vehicles + ([self.ego] if self.ego is not None else [])

    def _extend(self, v: Vehicle, ahead_m: float) -> None:
        while v.path.length_m - v.s_m < ahead_m:
            succ = self.graph.successors.get(v.path.lanelets[-1], ())
            if not succ:
                return
            v.path.extend(succ[int(self.rng.integers(len(succ)))])

    # -- stepping ---------------------------------------------------------------------------------------------
    def step(self, t_s: float, dt: float) -> None:
        """Advance every agent by ``dt`` seconds (the ego's path must already reach far enough ahead)."""
        self._occ = {}
        for v in self._all():
            lid = v.path.lanelet_at(v.s_m)
            i = v.path.lanelets.index(lid) if lid in v.path.lanelets else 0
            self._occ.setdefault(lid, []).append((v.s_m - v.path.starts_m[i], v))
        busy = {iid for iid, lanes in self.graph.internal.items() if any(lid in self._occ for lid in lanes)}
        waiting: dict[str, tuple[float, int]] = {}
        for v in self._all():
            ctrl = self._pending(v)
            if ctrl is not None and math.isfinite(v.ready_since_s) and not v.released:
                key = (v.ready_since_s, v.id)
                if ctrl[1].intersection_id not in waiting or key < waiting[ctrl[1].intersection_id]:
                    waiting[ctrl[1].intersection_id] = key
        self._ped_xy = np.array([p.pose()[:2] for p in self.pedestrians]).reshape(-1, 2)
        accel = [self._accel(v, t_s, busy, waiting) for v in self._all()]
        for v, a in zip(self._all(), accel, strict=True):
            a = min(max(a, -v.b_max), v.a_max)
            v_new = max(0.0, v.v_mps + a * dt)
            v.accel_mps2 = (v_new - v.v_mps) / dt
            v.s_m += 0.5 * (v.v_mps + v_new) * dt
            v.v_mps = v_new
            while v.next_stop < len(v.path.stops) and v.front_s_m > v.path.stops[v.next_stop][0] + 0.5:
                v.next_stop += 1  # passed the line
                v.stopped_since_s = v.ready_since_s = math.nan
                v.released = False
            if v.v_mps >= 0.2:
                v.still_since_s = math.nan
            elif not math.isfinite(v.still_since_s):
                v.still_since_s = t_s
        for ped in self.pedestrians:
            ped.step(t_s, dt, self.rng)
        self._recycle(t_s)

    def _pending(self, v: Vehicle) -> tuple[float, StopControl] | None:
        return v.path.stops[v.next_stop] if v.next_stop < len(v.path.stops) else None

    def _leader_gap(self, v: Vehicle, horizon_m: float = 80.0) -> tuple[float, float]:
        """Bumper-to-bumper gap and closing speed to the nearest vehicle ahead on this vehicle's lanelet chain."""
        best, dv = math.inf, 0.0
        i0 = max(int(np.searchsorted(v.path.starts_m, v.s_m, side="right")) - 1, 0)
        for i in range(i0, len(v.path.lanelets)):
            start = v.path.starts_m[i]
            if start > v.s_m + horizon_m:
                break
            for s_loc, other in self._occ.get(v.path.lanelets[i], ()):
                if other is v:
                    continue
                s_other = start + s_loc
                if s_other <= v.s_m:
                    continue
                gap = s_other - v.s_m - 0.5 * (v.length_m + other.length_m)
                if gap < best:
                    best, dv = gap, v.v_mps - other.v_mps
            if math.isfinite(best):
                break
        return best, dv

    def _conflict_accel(self, v: Vehicle) -> float:
        """Wait before a lanelet that crosses one another vehicle is on (yielding inside junctions)."""
        i = int(np.searchsorted(v.path.starts_m, v.front_s_m, side="right")) - 1
        if i + 1 >= len(v.path.lanelets):
            return math.inf
        nxt = v.path.lanelets[i + 1]
        crossing = self.graph.conflicts.get(nxt)
        if not crossing or not any(o is not v for lid in crossing for _, o in self._occ.get(lid, ())):
            return math.inf
        d_entry = v.path.starts_m[i + 1] - v.front_s_m - 0.5
        if d_entry < v.v_mps**2 / (2 * v.b_max):
            return math.inf  # too close to stop: committed
        return v.stop_accel(d_entry)

    def _pedestrian_gap(self, v: Vehicle, horizon_m: float = 25.0, half_lane_m: float = 1.6) -> float:
        """Gap to the nearest pedestrian in this vehicle's lane ahead (vehicles yield to walkers)."""
        if not len(self._ped_xy):
            return math.inf
        x, y, yaw = v.path.pose_at(v.s_m)
        rel = self._ped_xy - (x, y)
        c, s = math.cos(yaw), math.sin(yaw)
        along = rel[:, 0] * c + rel[:, 1] * s
        lat = -rel[:, 0] * s + rel[:, 1] * c
        hit = (along > 0) & (along < horizon_m) & (np.abs(lat) < half_lane_m)
        if not hit.any():
            return math.inf
        return float(along[hit].min()) - 0.5 * v.length_m - 0.5

    def _accel(self, v: Vehicle, t_s: float, busy: set[str], waiting: dict[str, tuple[float, int]]) -> float:
        v0 = v.path.speed_limit(v.s_m, v.v_max_mps, v.b_comf)
        gap, dv = self._leader_gap(v)
        a = v.idm(v0, gap, dv)
        gap_ped = self._pedestrian_gap(v)
        if math.isfinite(gap_ped):
            a = min(a, v.idm(v0, gap_ped, v.v_mps))
        a = min(a, self._conflict_accel(v))
        if v.path.closed:
            a = min(a, v.stop_accel(v.path.length_m - v.front_s_m - 1.0))
        pending = self._pending(v)
        if pending is None:
            return a
        s_line, ctrl = pending
        gap_line = s_line - 0.8 - v.front_s_m
        must_stop = True
        if ctrl.kind == "light":
            state = self.graph.light_state(ctrl, t_s)
            if state == "green":
                must_stop = False
            elif state == "yellow" and (gap_line < 1.0 or v.v_mps**2 / (2 * max(gap_line, 0.1)) > v.b_comf):
                must_stop = False
        elif v.released:
            must_stop = False
        else:
            if v.v_mps < 0.2 and gap_line < 3.0:
                if not math.isfinite(v.stopped_since_s):
                    v.stopped_since_s = t_s
                if t_s - v.stopped_since_s >= v.rng_dwell_s and not math.isfinite(v.ready_since_s):
                    v.ready_since_s = t_s
            patient = t_s - v.ready_since_s < SIGN_PATIENCE_S  # then go when the crossing paths are clear
            if math.isfinite(v.ready_since_s) and (ctrl.intersection_id not in busy or not patient):
                if waiting.get(ctrl.intersection_id, (v.ready_since_s, v.id)) == (v.ready_since_s, v.id):
                    must_stop = False
                    v.released = True
                    busy.add(ctrl.intersection_id)
        if must_stop:
            a = min(a, v.stop_accel(gap_line - 0.3))
        return a

    def _stuck(self, v: Vehicle, t_s: float) -> bool:
        """Standing for ``STUCK_S`` and not queued at a red light: a deadlock or a jam; the vehicle leaves."""
        if not math.isfinite(v.still_since_s) or t_s - v.still_since_s < STUCK_S:
            return False
        pending = self._pending(v)
        return pending is None or pending[1].kind != "light" or self.graph.light_state(pending[1], t_s) != "red"

    def _recycle(self, t_s: float = 0.0) -> None:
        center = self._center()
        keep: list[Vehicle] = []
        for v in self.vehicles:
            self._extend(v, 120.0)
            x, y, _ = v.path.pose_at(v.s_m)
            at_end = v.s_m >= v.path.length_m - 0.5 * v.length_m
            near = math.hypot(x - center[0], y - center[1]) <= self.despawn_m
            if not at_end and near and not self._stuck(v, t_s):
                keep.append(v)
        self.vehicles = keep
        self.pedestrians = [p for p in self.pedestrians
                            if float(np.min(np.hypot(*(p.path_xy - center).T))) <= self.despawn_m]
        self.populate(center, initial=False)

    def _center(self) -> FloatArray:
        if self.ego is None:
            return np.zeros(2)
        x, y, _ = self.ego.path.pose_at(self.ego.s_m)
        return np.array([x, y])
