"""Traffic channels from log tracks and from lidar-derived tracks."""

from __future__ import annotations

import math

import numpy as np

from mapcheck.geo import SE2
from mapcheck.grid.fusion import Fuser, FusionParams
from mapcheck.grid.tracking import LidarTracker, cluster_obstacles
from mapcheck.grid.traffic import TrafficParams
from tests.grid.synthetic import Box, make_frame, tracks_of

NS = 1_000_000_000


def _cells(g, xy):
    r, c, inside = g.spec.ego_to_index(np.asarray(xy, dtype=np.float64))
    assert inside.all()
    return r, c


def _crossing_drive(fuser, ego, n=40, speed=8.0, dt=0.1, y0=-16.0, x=20.0):
    """A car crosses in front of the ego along +map y at ``speed``; frames carry its tracks."""
    for i in range(n):
        t = int(i * dt * NS)
        tr = tracks_of(t, [7], [[x, y0 + speed * i * dt]], [[0.0, speed]])
        fuser.update(make_frame(t, ego, [], tracks=tr, n_beams=4, n_azimuth=64))
    return int((n - 1) * dt * NS)


def test_moving_object_direction_relative_to_ego():
    for ego_yaw in (0.0, math.pi / 2, -math.pi / 4):
        f = Fuser()
        ego = SE2(0.0, 0.0, ego_yaw)
        _crossing_drive(f, ego)
        g = f.snapshot()
        assert g.valid["tracks"] and not g.tracks_derived
        # The path point (20, 0) in the map, seen from the ego.
        p_ego = ego.inverse().apply(np.array([[20.0, 0.0]]))
        r, c = _cells(g, p_ego)
        cos_, sin_, dens = (g.channel(n)[r, c][0] for n in ("traffic_cos", "traffic_sin", "traffic_density"))
        assert dens > 0.5
        rel = math.pi / 2 - ego_yaw  # motion along +map y, relative to the ego heading
        assert math.isclose(math.atan2(sin_, cos_), math.atan2(math.sin(rel), math.cos(rel)), abs_tol=0.02)
        assert math.isclose(math.hypot(cos_, sin_), dens, rel_tol=1e-3)
        # Off the path: nothing.
        r, c = _cells(g, ego.inverse().apply(np.array([[10.0, 0.0], [30.0, 5.0]])))
        assert not g.channel("traffic_density")[r, c].any()


def test_traffic_decays_with_time():
    params = FusionParams(traffic=TrafficParams(decay_s=5.0))
    f = Fuser(params=params)
    ego = SE2()
    t_end = _crossing_drive(f, ego)
    g0 = f.snapshot()
    r, c = _cells(g0, [[20.0, 0.0]])
    d0 = float(g0.channel("traffic_density")[r, c][0])
    # 10 s later, no more tracks of that car.
    t1 = t_end + 10 * NS
    none = tracks_of(t1, [], np.zeros((0, 2)), np.zeros((0, 2)))
    f.update(make_frame(t1, ego, [], tracks=none, n_beams=4, n_azimuth=64))
    g1 = f.snapshot()
    d1 = float(g1.channel("traffic_density")[r, c][0])
    big_d0 = -math.log(1 - d0) * 0.5
    expected = 1 - math.exp(-big_d0 * math.exp(-10.0 / 5.0) / 0.5)
    assert d1 < d0 and math.isclose(d1, expected, rel_tol=0.02)


def test_slow_objects_leave_no_history():
    f = Fuser()
    for i in range(20):
        t = int(i * 0.1 * NS)
        tr = tracks_of(t, [1, 2], [[15.0, 0.3 * i * 0.1], [25.0, 0.0]], [[0.0, 0.3], [0.0, 0.0]])
        f.update(make_frame(t, SE2(), [], tracks=tr, n_beams=4, n_azimuth=64))
    assert not f.snapshot().channel("traffic_density").any()


def test_derived_tracks_from_moving_lidar_cluster():
    f = Fuser()
    static = Box(10.0, 8.0, 0.0, 4.0, 1.8, 0.0, 1.5)  # a parked car
    speed = 6.0
    for i in range(30):
        t = int(i * 0.1 * NS)
        car = Box(25.0, -15.0 + speed * i * 0.1, math.pi / 2, 4.5, 1.8, 0.0, 1.5)
        f.update(make_frame(t, SE2(), [car, static], n_beams=32, n_azimuth=1024))
    tr = f.last_tracks
    assert tr is not None and tr.derived and tr.n >= 1
    k = int(np.argmin(np.abs(tr.xy_m[:, 0] - 25.0)))
    assert abs(tr.xy_m[k, 0] - 25.0) < 1.5
    np.testing.assert_allclose(tr.velocity_mps[k], [0.0, speed], atol=1.0)
    assert not np.any(np.linalg.norm(tr.xy_m - [10.0, 8.0], axis=1) < 3.0)  # the parked car is not output
    g = f.snapshot()
    assert g.tracks_derived and g.valid["tracks"]
    r, c = _cells(g, [[tr.xy_m[k, 0], -2.0]])  # on the derived track's path
    assert g.channel("traffic_density")[r, c][0] > 0.3
    assert g.channel("traffic_sin")[r, c][0] > 0.3  # moving to the ego's left
    r, c = _cells(g, [[10.0, 8.0]])
    assert g.channel("traffic_density")[r, c][0] == 0.0


def test_clusters_and_tracker_units():
    f = Fuser()
    fr = make_frame(0, SE2(), [Box(20.0, 0.0, 0.0, 4.0, 2.0, 0.0, 1.5)], n_beams=32, n_azimuth=1024)
    f.world.reset(np.zeros(2))
    res = f._lidar.integrate(f.world, fr)
    det = cluster_obstacles(res.obstacle_cells, f.world.grid, f.params.tracker)
    assert det.xy_m.shape[0] == 1
    assert abs(det.xy_m[0, 1]) < 1.0 and 17.5 < det.xy_m[0, 0] < 20.0  # only the visible faces
    trk = LidarTracker()
    for i in range(5):
        out = trk.update(i * NS // 10, det)
    assert out.n == 0  # static: confirmed but not moving


def test_log_tracks_suppress_derivation():
    f = Fuser()
    car = Box(25.0, 0.0, 0.0, 4.5, 1.8, 0.0, 1.5)
    t = 0
    f.update(make_frame(t, SE2(), [car], tracks=tracks_of(t, [], np.zeros((0, 2)), np.zeros((0, 2))), n_azimuth=256))
    g = f.snapshot()
    assert g.valid["tracks"] and not g.tracks_derived
