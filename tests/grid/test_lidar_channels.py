"""Lidar channels against hand-computable ray-cast scenes."""

from __future__ import annotations

import numpy as np

from mapcheck.geo import SE2
from mapcheck.grid.fusion import CHANNELS, Fuser
from tests.grid.synthetic import Box, Paint, make_frame

BOX = Box(15.0, 0.0, 0.0, 2.0, 2.0, 0.0, 1.5)  # x 14..16, y -1..1, 1.5 m tall


def _cells(fr, xy):
    r, c, inside = fr.spec.ego_to_index(np.asarray(xy, dtype=np.float64))
    assert inside.all()
    return r, c


def _fused(frames):
    f = Fuser()
    for fr in frames:
        f.update(fr)
    return f.snapshot()


def test_channels_constant_and_shape():
    g = _fused([make_frame(0, SE2(), [BOX], n_azimuth=512)])
    assert g.channels == CHANNELS
    assert g.grid.shape == (len(CHANNELS), 320, 256) and g.grid.dtype == np.float32
    assert g.valid["lidar"] and not g.valid["camera"]


def test_box_occupied_free_before_unknown_behind():
    frames = [make_frame(i * 100_000_000, SE2(), [BOX], n_azimuth=1800) for i in range(3)]
    g = _fused(frames)
    occ = g.channel("occupancy")
    # The box's front face (x = 14.0) is hit: the cell just in front of 14.0 m holds the returns.
    r, c = _cells(g, [[13.95, 0.0], [13.95, 0.5], [13.95, -0.5]])
    assert (occ[r, c] > 0.9).all(), occ[r, c]
    # Between the sensor (x = 1) and the box: free.
    r, c = _cells(g, [[5.0, 0.0], [9.0, 0.0], [12.5, 0.0], [9.0, 0.4]])
    assert (occ[r, c] < 0.25).all(), occ[r, c]
    # Behind the box, in its shadow: never observed.
    r, c = _cells(g, [[17.0, 0.0], [25.0, 0.0], [40.0, 0.3]])
    np.testing.assert_allclose(occ[r, c], 0.5, atol=1e-6)
    # Beside the box the ground is seen far beyond 16 m.
    r, c = _cells(g, [[20.0, 5.0], [20.0, -5.0]])
    assert (occ[r, c] < 0.25).all()
    # Behind the ego (x < -20 m) ground rings reach: free too; outside any ring reach it stays unknown.
    assert np.isclose(occ[-1, 0], 0.5) or occ[-1, 0] < 0.5


def test_logodds_clamped():
    frames = [make_frame(i * 100_000_000, SE2(), [BOX], n_azimuth=1024) for i in range(20)]
    g = _fused(frames)
    occ = g.channel("occupancy")
    assert occ.max() <= 1 / (1 + np.exp(-3.5)) + 1e-5
    assert occ.min() >= 1 / (1 + np.exp(2.0)) - 1e-5


def test_elevation_of_box_top():
    # Sensor at 1.8 m; the top of a 1.2 m box ~10 m ahead is seen by the downward rings.
    box = Box(12.0, 0.0, 0.0, 3.0, 3.0, 0.0, 1.2)
    g = _fused([make_frame(0, SE2(), [box], n_beams=128, fov_deg=(-25.0, 0.0), n_azimuth=1800)])
    el = g.channel("elevation") * 3.0  # documented scale: 0..3 m
    xs, ys = np.meshgrid(np.arange(10.9, 13.2, 0.26), np.arange(-1.2, 1.3, 0.26), indexing="ij")
    r, c = _cells(g, np.column_stack([xs.ravel(), ys.ravel()]))
    top = el[r, c]
    assert (top > 0).sum() >= 20
    np.testing.assert_allclose(top[top > 0], 1.2, atol=0.05)
    r, c = _cells(g, [[6.0, 0.0], [12.0, 6.0], [20.0, -4.0]])
    np.testing.assert_allclose(el[r, c], 0.0, atol=0.05)


def test_obstacles_above_sloped_ground_not_a_plane():
    # 6 % slope along map x: ground 3 m higher at 50 m. A flat-plane assumption would call it an obstacle.
    box = Box(15.0, 0.0, 0.0, 2.0, 2.0, 0.0, 15.0 * 0.06 + 1.5)
    fr = make_frame(0, SE2(), [box], slope=0.06, n_beams=64, n_azimuth=1800)
    g = _fused([fr])
    occ = g.channel("occupancy")
    r, c = _cells(g, [[10.0, 4.0], [25.0, 4.0], [35.0, -6.0]])
    assert (occ[r, c] < 0.5).all(), occ[r, c]
    r, c = _cells(g, [[13.95, 0.0]])
    assert occ[r, c][0] > 0.6
    el = g.channel("elevation") * 3.0
    r, c = _cells(g, [[30.0, 5.0], [40.0, -5.0]])
    assert (el[r, c] < 0.2).all(), el[r, c]


def test_painted_line_intensity_peak():
    # A 0.5 m wide stop line across the lane 12 m ahead, a dense 128-beam sweep.
    line = Paint(12.0, 0.0, 0.0, 0.5, 8.0)
    g = _fused([make_frame(0, SE2(), [], [line], n_beams=128, fov_deg=(-25.0, 0.0), n_azimuth=2048)])
    inten = g.channel("intensity")
    r, c = _cells(g, [[12.0, -2.0], [12.0, 0.0], [12.0, 2.0]])
    assert (inten[r, c] > 0.8).all(), inten[r, c]
    # Column profile along x: the peak is at the line's cells (within one cell), asphalt is dim.
    xs = np.arange(6.0, 20.0, 0.26)
    r, c = _cells(g, np.column_stack([xs, np.full_like(xs, 1.0)]))
    prof = inten[r, c]
    seen = prof > 0
    assert abs(xs[np.argmax(prof)] - 12.0) <= 0.26 + 0.25
    far = seen & (np.abs(xs - 12.0) > 0.6)
    assert far.sum() > 10 and (prof[far] < 0.3).all()


def test_intensity_normalized_across_sensor_scales():
    line = Paint(10.0, 0.0, 0.0, 0.5, 8.0)
    kw = dict(n_beams=64, fov_deg=(-25.0, 0.0), n_azimuth=1024)
    a = _fused([make_frame(0, SE2(), [], [line], scale=255.0, **kw)]).channel("intensity")
    b = _fused([make_frame(0, SE2(), [], [line], scale=1.0, **kw)]).channel("intensity")
    c = _fused([make_frame(0, SE2(), [], [line], scale=65535.0, **kw)]).channel("intensity")
    np.testing.assert_allclose(a, b, atol=1e-4)
    np.testing.assert_allclose(a, c, atol=1e-4)
    assert 0.0 <= a.min() and a.max() <= 1.0


def test_empty_sweep_is_harmless():
    fr = make_frame(0, SE2(), [BOX], n_azimuth=256)
    empty = make_frame(0, SE2(), [], n_beams=1, fov_deg=(10.0, 10.0), n_azimuth=8)  # all rays to the sky
    assert empty.sweep.n_points == 0
    f = Fuser()
    f.update(empty)
    g = f.snapshot()
    assert not g.valid["lidar"] and not g.grid.any()
    f.update(fr)
    assert f.snapshot().valid["lidar"]
