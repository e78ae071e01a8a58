"""Simulated drives: ego limits and stop-line behaviour, traffic rules, routing passes, tracking."""

from __future__ import annotations

import math
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from mapcheck.hdmap.model import HDMap
from mapcheck.sim.camera import CameraConfig
from mapcheck.sim.drive import EGO_REAR_AXLE_M, DriveConfig, DriveSummary, drive
from mapcheck.sim.lanes import LaneGraph
from mapcheck.sim.lidar import LidarConfig
from mapcheck.sim.route import RoutePlanner
from mapcheck.sim.scene import Scene
from mapcheck.sim.tracking import Tracker
from mapcheck.sim.traffic import TrafficSim
from tests.sim.test_drive_fixture import grid_town, town_scene

# coarse sensors: these tests are about motion, not sensing
COARSE = {"lidar": LidarConfig(beams=32, azimuth_resolution_deg=2.0), "camera": CameraConfig(cell_m=1.0)}
FRONT_M = EGO_REAR_AXLE_M + 2.3  # base_link -> front bumper


@cache
def town(lights: bool = False) -> tuple[HDMap, Scene]:
    m = grid_town(3, 3, spacing_m=70.0, lights=lights)
    return m, town_scene(m, buildings=True)


@cache
def sign_drive(tmp: str) -> DriveSummary:
    m, sc = town()
    return drive(m, sc, Path(tmp) / "signs.mcap", DriveConfig(duration_s=40.0, seed=2, n_vehicles=6,
                                                               n_pedestrians=0, **COARSE))


@pytest.fixture(scope="module")
def signs(tmp_path_factory: pytest.TempPathFactory) -> DriveSummary:
    return sign_drive(str(tmp_path_factory.mktemp("signs")))


def test_ego_respects_acceleration_and_speed_limits(signs: DriveSummary) -> None:
    tr = signs.ego_trace
    assert np.all(np.abs(tr[:, 5]) <= 3.0 + 1e-9)
    assert np.all(tr[:, 4] <= 15.0 + 1e-9) and np.all(tr[:, 4] >= 0)
    # the accelerations are what the speeds did
    dv = np.diff(tr[:, 4]) / np.diff(tr[:, 0])
    assert np.all(tr[:, 6] == 1) and signs.segments == 1
    assert np.allclose(dv, tr[1:, 5], atol=1e-6)
    assert signs.distance_m > 100.0


def test_ego_stops_fully_at_stop_sign_lines(signs: DriveSummary) -> None:
    m, _ = town()
    tr = signs.ego_trace
    assert signs.full_stops >= 1 and len(signs.crossings) >= 1
    stopped = tr[:, 4] < 0.05
    # runs of standstill
    edges = np.flatnonzero(np.diff(np.concatenate([[0], stopped.astype(int), [0]])))
    runs = list(zip(edges[::2], edges[1::2], strict=True))
    assert runs
    for t_cross, sl_id, rule in signs.crossings:
        assert rule == "sign"
        sl = m.stop_lines[sl_id]
        before = [r for r in runs if tr[r[1] - 1, 0] <= t_cross]
        assert before, f"crossed stop line {sl_id} at {t_cross} s without stopping"
        a, b = before[-1]
        assert tr[b - 1, 0] - tr[a, 0] >= 0.9  # held the stop ~1-2 s
        x, y, yaw = tr[a, 1], tr[a, 2], tr[a, 3]
        front = np.array([x + FRONT_M * math.cos(yaw), y + FRONT_M * math.sin(yaw)])
        ahead = float(np.dot(sl.midpoint_m - front, [math.cos(yaw), math.sin(yaw)]))
        assert 0.1 < ahead < 3.0, f"stopped {ahead:.2f} m before line {sl_id}"


def test_traffic_lights_alternate_and_ego_never_runs_red(tmp_path: Path) -> None:
    m, sc = town(lights=True)
    graph = LaneGraph.from_map(m, seed=1)
    lights = [c for c in graph.controls.values() if c.kind == "light"]
    assert lights
    by_int: dict[str, list] = {}
    for c in lights:
        by_int.setdefault(c.intersection_id, []).append(c)
    for cs in by_int.values():
        for t in np.arange(0.0, 80.0, 0.5):
            states = {c.group: graph.light_state(c, float(t)) for c in cs}
            assert not (states.get(0) == "green" and states.get(1) == "green")
    s = drive(m, sc, tmp_path / "lights.mcap", DriveConfig(duration_s=45.0, seed=1, n_vehicles=4, n_pedestrians=0,
                                                           **COARSE))
    assert s.crossings
    ctrl_of = {c.stop_line_id: c for c in graph.controls.values()}
    for t, sl_id, rule in s.crossings:
        assert rule == "light"
        assert graph.light_state(ctrl_of[sl_id], t - 0.05) != "red" or graph.light_state(ctrl_of[sl_id], t) != "red"


def test_traffic_keeps_gaps_and_stops_at_lines() -> None:
    m, _ = town()
    graph = LaneGraph.from_map(m)
    sim = TrafficSim(graph, np.random.default_rng(3), n_vehicles=24, n_pedestrians=0, spawn_min_m=0.0,
                     spawn_max_m=400.0, despawn_m=1e9)
    sim.populate(np.array([70.0, 70.0]))
    assert len(sim.vehicles) >= 15
    stopped_at_line = 0
    for k in range(1, 601):
        sim.step(k * 0.05, 0.05)
        by_lane: dict[int, list[tuple[float, float]]] = {}
        for v in sim.vehicles:
            lid = v.path.lanelet_at(v.s_m)
            i = v.path.lanelets.index(lid)
            by_lane.setdefault(lid, []).append((v.s_m - v.path.starts_m[i], v.length_m))
            if v.next_stop < len(v.path.stops) and v.v_mps < 0.05:
                if v.path.stops[v.next_stop][0] - v.front_s_m < 3.0:
                    stopped_at_line += 1
        for cars in by_lane.values():
            cars.sort()
            for (s0, l0), (s1, l1) in zip(cars, cars[1:], strict=False):
                assert s1 - s0 - 0.5 * (l0 + l1) > -0.2  # no overlap between followers
    assert stopped_at_line > 0


def test_passes_use_different_approaches_of_the_focus_intersection() -> None:
    m, _ = town()
    graph = LaneGraph.from_map(m)
    planner = RoutePlanner(graph, np.random.default_rng(0), passes=3)
    path = planner.start()
    for _ in range(6):
        planner.extend(path)
    focus = set(planner.approaches[planner.focus])
    visited = [lid for lid in path.lanelets if lid in focus]
    assert len(visited) >= 3 and len(set(visited[:3])) == 3
    assert not planner.plan and planner.segments == 1  # a closed grid: one segment links all passes
    for a, b in zip(path.lanelets, path.lanelets[1:], strict=False):
        assert b in graph.successors[a]  # the route follows lanelet successors


def test_tracker_range_misses_and_id_switches() -> None:
    tr = Tracker(np.random.default_rng(0), range_m=60.0, miss=0.0, id_switch=0.0)
    agents = np.array([[30.0, 0.0, 0.0, 5.0, 0.0, 4.6, 1.9], [80.0, 0.0, 0.0, 5.0, 0.0, 4.6, 1.9],
                       [20.0, 5.0, 0.0, 0.0, 0.0, 0.5, 0.6]])
    ego = np.zeros(2)
    a = tr.observe(1, 0.0, ego, agents, [7, 8, 9], [1, 1, 5], np.array([50.0, 50.0, 0.0]))
    assert a.n == 1 and a.label[0] == 1 and a.frame_id == "map"  # out of range / not seen by the lidar
    assert np.allclose(a.xy_m[0], [30.0, 0.0], atol=1.0)
    b = tr.observe(2, 0.1, ego, agents, [7, 8, 9], [1, 1, 5], np.array([50.0, 50.0, 0.0]))
    assert b.track_id[0] == a.track_id[0]
    c = tr.observe(3, 2.0, ego, agents, [7, 8, 9], [1, 1, 5], np.array([50.0, 50.0, 0.0]))
    assert c.track_id[0] != a.track_id[0]  # lost for > 1 s: a new id
    noisy = Tracker(np.random.default_rng(1), 60.0, miss=0.3, id_switch=0.0)
    seen = sum(noisy.observe(k, k * 0.1, ego, agents, [7, 8, 9], [1, 1, 5], np.array([50.0, 0, 0])).n
               for k in range(200))
    assert 110 < seen < 170


def test_open_map_ends_segments_and_restarts(tmp_path: Path) -> None:
    """On a lane chain that ends, the ego stops at its end and a new segment starts after a log-time gap."""
    m = grid_town(3, 1, spacing_m=60.0, min_approaches=2)  # one road, a stop sign in the middle, dead ends
    sc = town_scene(m, buildings=False)
    s = drive(m, sc, tmp_path / "open.mcap", DriveConfig(duration_s=40.0, seed=3, passes=2, n_vehicles=0,
                                                          n_pedestrians=0, **COARSE))
    tr = s.ego_trace
    assert s.segments >= 2 and tr[-1, 6] == s.segments
    same = np.diff(tr[:, 6]) == 0
    assert np.all(np.abs(tr[:, 5]) <= 3.0 + 1e-9)
    assert np.allclose((np.diff(tr[:, 4]) / np.diff(tr[:, 0]))[same], tr[1:, 5][same], atol=1e-6)
    first_end = int(np.flatnonzero(~same)[0])
    assert tr[first_end, 4] < 0.05  # stopped at the end of the lanes before the restart
    assert s.passes_done == 2  # both approaches of the stop-sign junction, one per segment
    from rosbags.highlevel import AnyReader

    with AnyReader([tmp_path / "open.mcap"]) as reader:
        stamps = sorted(t for c, t, _ in reader.messages() if c.topic == "/localization/odometry")
    gaps = np.diff(stamps)
    assert int(np.sum(gaps > 0.5e9)) == s.segments - 1 and gaps.max() == pytest.approx(1.05e9, abs=1e6)


def test_vehicles_yield_to_pedestrians_in_their_lane() -> None:
    from mapcheck.sim.lanes import LanePath
    from mapcheck.sim.traffic import Pedestrian, Vehicle

    m, _ = town()
    graph = LaneGraph.from_map(m)
    lid = next(lid for lid in sorted(graph.centerlines) if graph.lengths[lid] > 45 and lid not in graph.controls)
    c = graph.centerlines[lid]
    p_xy = c[int(40 / 0.5)]
    d = c[int(40 / 0.5) + 1] - p_xy
    n = np.array([-d[1], d[0]]) / np.linalg.norm(d)
    sim = TrafficSim(graph, np.random.default_rng(0), n_vehicles=0, n_pedestrians=0)
    veh = Vehicle(1, LanePath(graph, lid), 3.0, 8.0)
    sim.vehicles.append(veh)
    ped = Pedestrian(2, np.array([p_xy - 4 * n, p_xy + 4 * n]), 4.0, 0.0)  # standing mid-lane
    ped.pause_until_s = 1e9
    sim.pedestrians.append(ped)
    for k in range(1, 201):
        sim.step(k * 0.05, 0.05)
    assert veh.v_mps < 0.05
    assert 0.0 < 40.0 - veh.front_s_m < 4.0


def test_vehicles_wait_for_crossing_traffic_inside_junctions() -> None:
    from mapcheck.sim.lanes import LanePath
    from mapcheck.sim.traffic import Vehicle

    graph = LaneGraph.from_map(grid_town(3, 3, spacing_m=70.0, min_approaches=5))  # uncontrolled junctions
    assert not graph.controls and graph.conflicts
    x, y = next((a, b) for a, bs in sorted(graph.conflicts.items()) for b in sorted(bs))
    sim = TrafficSim(graph, np.random.default_rng(0), n_vehicles=0, n_pedestrians=0)
    path_b = LanePath(graph, y)
    path_b.extend(graph.successors[y][0])
    b = Vehicle(1, path_b, 2.5, 2.0, v_max_mps=2.0)
    pre = graph.predecessors[x][0]
    path_a = LanePath(graph, pre)
    path_a.extend(x)
    path_a.extend(graph.successors[x][0])
    a = Vehicle(2, path_a, graph.lengths[pre] - 18.0, 6.0)
    sim.vehicles += [b, a]
    waited = False
    for k in range(1, 400):
        sim.step(k * 0.05, 0.05)
        b_on_y = b.path.lanelet_at(b.s_m) == y
        a_in_x = a.front_s_m > path_a.starts_m[1]
        assert not (b_on_y and a_in_x and a.v_mps > 0.5 and k > 5), f"tick {k}: entered across occupied {y}"
        waited |= b_on_y and a.v_mps < 0.05
    assert waited and a.front_s_m > path_a.starts_m[2] - 5  # it waited, then went through
