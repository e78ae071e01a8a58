"""Drives do not deadlock: a stuck vehicle leaves, a stop-sign queue clears, and the drive reports its standing."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from mapcheck.sim.drive import DriveConfig, drive, lines_near_trace
from mapcheck.sim.lanes import LaneGraph, LanePath
from mapcheck.sim.traffic import SIGN_PATIENCE_S, STUCK_S, TrafficSim, Vehicle
from tests.sim.test_drive import COARSE, town


def _free_lane(graph: LaneGraph) -> int:
    return next(lid for lid in sorted(graph.centerlines) if graph.lengths[lid] > 45 and lid not in graph.controls)


def test_a_vehicle_stuck_off_any_red_light_leaves() -> None:
    m, _ = town()
    graph = LaneGraph.from_map(m)
    lid = _free_lane(graph)
    sim = TrafficSim(graph, np.random.default_rng(0), n_vehicles=0, n_pedestrians=0, despawn_m=1e9)
    blocker = Vehicle(1, LanePath(graph, lid), 30.0, 0.0, v_max_mps=0.0)  # broken down: never moves
    follower = Vehicle(2, LanePath(graph, lid), 10.0, 5.0)
    sim.vehicles += [blocker, follower]
    dt, k = 0.05, 0
    while blocker in sim.vehicles and k < int((STUCK_S + 5.0) / dt):
        k += 1
        sim.step(k * dt, dt)
    assert blocker not in sim.vehicles
    assert STUCK_S <= k * dt <= STUCK_S + 1.0
    assert follower in sim.vehicles and math.isfinite(follower.still_since_s)  # it stood, queued behind
    for j in range(k + 1, k + 100):
        sim.step(j * dt, dt)
    assert follower.v_mps > 1.0  # the queue clears


def test_a_stop_sign_waits_at_most_its_patience_for_a_busy_junction() -> None:
    m, _ = town()  # stop signs at every junction
    graph = LaneGraph.from_map(m)
    lid, ctrl = next((lid, c) for lid, c in sorted(graph.controls.items()) if graph.lengths[lid] > 30)
    sim = TrafficSim(graph, np.random.default_rng(0), n_vehicles=0, n_pedestrians=0, despawn_m=1e9)
    path = LanePath(graph, lid)
    for s in graph.successors[lid][:1]:
        path.extend(s)
    waiting = Vehicle(1, path, ctrl.s_local_m - 8.0, 0.0)
    inside = sorted(graph.internal[ctrl.intersection_id] - set(path.lanelets))[0]
    parked = Vehicle(2, LanePath(graph, inside), 3.0, 0.0, v_max_mps=0.0)  # keeps the junction busy
    sim.vehicles += [waiting, parked]
    dt = 0.05
    went = math.nan
    for k in range(1, int(30.0 / dt)):
        sim.step(k * dt, dt)
        if waiting.released and math.isnan(went):
            went = k * dt
    assert math.isfinite(went) and went >= SIGN_PATIENCE_S  # it waited for the junction, then went
    assert waiting.front_s_m > ctrl.s_local_m + 1.0


def test_drive_reports_standing_time_and_lines_passed_near(tmp_path: Path) -> None:
    m, sc = town()
    s = drive(m, sc, tmp_path / "d.mcap", DriveConfig(duration_s=20.0, seed=2, n_vehicles=4, n_pedestrians=0, **COARSE))
    facts = s.to_json()
    assert facts["standing_s"] == s.standing_s
    assert 0.0 <= s.standing_s <= 20.0
    stand = float(np.sum(s.ego_trace[:, 4] < 0.05)) / 20.0
    assert abs(s.standing_s - stand) < 1e-6
    assert set(s.stop_lines_passed) <= set(s.lines_within_10m)  # a line crossed was within 10 m
    near = lines_near_trace(m, s.ego_trace[:, 1:3], 10.0)
    assert near == s.lines_within_10m and len(near) < len(m.stop_lines)
    assert lines_near_trace(m, np.zeros((0, 2)), 10.0) == []
