"""The lidar model: paint brightness vs wear, beam-geometry point density, occlusion, noise, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mapcheck.geo import SE2, SE3
from mapcheck.sim.lidar import Lidar, LidarConfig, Obstacles
from mapcheck.sim.scene import Material, Scene

RES = 0.1


def flat_scene(size_m: float = 240.0, boxes: np.ndarray | None = None, cylinders: np.ndarray | None = None,
               band_x: tuple[float, float] | None = None, visibility: float = 1.0) -> Scene:
    n = int(size_m / RES)
    material = np.full((n, n), Material.ASPHALT, np.uint8)
    paint = np.zeros((n, n), np.uint8)
    origin = np.array([-size_m / 2, -size_m / 2])
    if band_x is not None:
        c0 = int((band_x[0] - origin[0]) / RES)
        c1 = int((band_x[1] - origin[0]) / RES)
        paint[:, c0:c1] = int(round(255 * visibility))
    b = np.zeros((0, 8)) if boxes is None else np.asarray(boxes, float).reshape(-1, 8)
    c = np.zeros((0, 5)) if cylinders is None else np.asarray(cylinders, float).reshape(-1, 5)
    return Scene(origin, RES, material, paint, np.zeros((n, n), np.float32), b, c)


def cast(scene: Scene, cfg: LidarConfig | None = None, seed: int = 0, yaw: float = 0.0,
         dynamic: np.ndarray | None = None):  # noqa: ANN201
    lidar = Lidar(cfg or LidarConfig())
    pose = SE3.from_se2(SE2(0.0, 0.0, yaw)).compose(lidar.config.base_T_sensor)
    return lidar, lidar.cast(scene, Obstacles(scene.boxes, scene.cylinders), pose, np.random.default_rng(seed), 7,
                             dynamic)


def test_stop_line_returns_brighter_in_proportion_to_visibility() -> None:
    band = (10.0, 10.5)
    excess = {}
    for vis in (0.0, 0.25, 0.5, 1.0):
        _, res = cast(flat_scene(band_x=band, visibility=vis), LidarConfig(beams=128, dropout=0.0), seed=3)
        p, inten = res.points_map, res.sweep.intensity
        r = np.hypot(p[:, 0], p[:, 1])
        front = np.abs(p[:, 1]) < 4.0
        on_line = front & (p[:, 0] > band[0] + 0.05) & (p[:, 0] < band[1] - 0.05)
        asphalt = front & (np.abs(r - 10.25) < 1.5) & ~((p[:, 0] > band[0] - 0.1) & (p[:, 0] < band[1] + 0.1))
        assert on_line.sum() >= 10 and asphalt.sum() >= 30
        excess[vis] = inten[on_line].mean() / inten[asphalt].mean() - 1.0
    assert abs(excess[0.0]) < 0.05
    # brightness above asphalt grows linearly with visibility: (0.85 - 0.08) / 0.08 ~ 9.6 at full paint
    slope = excess[1.0]
    assert 7.0 < slope < 12.0
    for vis in (0.25, 0.5):
        assert excess[vis] == pytest.approx(slope * vis, rel=0.15)


def test_ground_rings_follow_beam_geometry() -> None:
    lidar, res = cast(flat_scene(), LidarConfig(beams=32, dropout=0.0, weak_signal=1e-9))
    cfg = lidar.config
    p = res.sweep.points_sensor.astype(np.float64)
    r = np.hypot(p[:, 0], p[:, 1])
    h = cfg.mount_xyz_m[2]
    rings = res.sweep.ring
    assert rings is not None
    radii, counts = [], []
    for k, e in enumerate(cfg.elevations_rad):
        sel = rings == k
        if e >= -math.radians(1.3) or not sel.any():
            continue
        expected = h / math.tan(-e)
        if expected > cfg.max_range_m:
            continue
        radii.append(float(np.median(r[sel])))
        counts.append(int(sel.sum()))
        assert radii[-1] == pytest.approx(expected, rel=0.01)
    radii_a = np.array(radii)
    # every ring has one return per azimuth column, so arc spacing grows linearly with range
    assert np.all(np.array(counts) == cfg.n_azimuth)
    arc = 2 * math.pi * radii_a / cfg.n_azimuth
    assert np.allclose(arc / radii_a, 2 * math.pi / cfg.n_azimuth)
    # ring spacing grows ~ r^2 * d_elevation / h
    gaps = np.diff(radii_a[::-1])[::-1]  # outer-to-inner order reversed back: gaps between neighbours
    assert np.all(np.diff(np.sort(np.abs(gaps))) >= 0)
    de = math.radians((cfg.elevation_max_deg - cfg.elevation_min_deg) / (cfg.beams - 1))
    mid = 0.5 * (radii_a[:-1] + radii_a[1:])
    far = mid > 10
    assert np.allclose(np.abs(gaps[far]), mid[far] ** 2 * de / h, rtol=0.25)
    # hence ground density (points per m^2) falls ~ r^-3 on flat ground
    bins = np.array([6.0, 9.0, 14.0, 21.0, 32.0, 48.0])
    n_bin = np.histogram(r, bins)[0]
    dens = n_bin / (math.pi * np.diff(bins**2))
    slope = np.polyfit(np.log(0.5 * (bins[1:] + bins[:-1])), np.log(dens), 1)[0]
    assert -3.6 < slope < -2.4


def test_wall_density_falls_with_range_squared() -> None:
    # faces 10 m and 20 m from the sensor (mounted at x = 1 m)
    walls = np.array([[11.5, 0.0, 0.0, 1.0, 30.0, 0.0, 6.0, Material.BUILDING],
                      [-19.5, 0.0, 0.0, 1.0, 30.0, 0.0, 6.0, Material.BUILDING]])
    _, res = cast(flat_scene(boxes=walls), LidarConfig(beams=128, dropout=0.0))
    p = res.points_map

    def density(x_face: float) -> float:
        sel = (np.abs(p[:, 0] - x_face) < 0.1) & (np.abs(p[:, 1]) < 2.0) & (p[:, 2] > 1.0) & (p[:, 2] < 3.0)
        return float(sel.sum()) / (4.0 * 2.0)

    assert density(11.0) / density(-19.0) == pytest.approx(4.0, rel=0.15)


def test_box_occludes_ground_behind_it() -> None:
    box = np.array([[10.0, 0.0, 0.0, 2.0, 4.0, 0.0, 2.5, Material.BUILDING]])
    _, free = cast(flat_scene())
    _, hidden = cast(flat_scene(boxes=box))

    def shadow(res) -> np.ndarray:  # noqa: ANN001
        p = res.points_map
        return (p[:, 0] > 11.5) & (np.abs(p[:, 1]) < 1.5 * p[:, 0] / 11.0) & (p[:, 2] < 0.1)

    assert shadow(free).sum() > 100
    assert shadow(hidden).sum() == 0
    face = hidden.points_map[(hidden.material == Material.BUILDING)]
    assert face.shape[0] > 50
    assert np.all(face[:, 0] > 8.9) and np.median(face[:, 0]) == pytest.approx(9.0, abs=0.05)


def test_cylinders_and_dynamic_boxes_are_hit() -> None:
    pole = np.array([[8.0, 0.0, 0.2, 4.0, Material.METAL]])
    car = np.array([[0.0, 12.0, 0.0, 4.6, 1.9, 0.0, 1.5, Material.VEHICLE]])
    _, res = cast(flat_scene(cylinders=pole), dynamic=car)
    metal = res.points_map[res.material == Material.METAL]
    assert metal.shape[0] > 10
    assert np.all(np.hypot(metal[:, 0] - 8.0, metal[:, 1]) < 0.3)
    assert res.dynamic_hits.shape == (1,) and res.dynamic_hits[0] > 20
    veh = res.points_map[res.material == Material.VEHICLE]
    assert np.all(veh[:, 1] > 11.0 - 0.1)


def test_range_noise_and_determinism() -> None:
    wall = np.array([[20.5, 0.0, 0.0, 1.0, 40.0, 0.0, 8.0, Material.BUILDING]])
    _, a = cast(flat_scene(boxes=wall), LidarConfig(beams=64), seed=5)
    _, b = cast(flat_scene(boxes=wall), LidarConfig(beams=64), seed=5)
    _, c = cast(flat_scene(boxes=wall), LidarConfig(beams=64), seed=6)
    assert np.array_equal(a.sweep.points_sensor, b.sweep.points_sensor)
    assert np.array_equal(a.sweep.intensity, b.sweep.intensity)
    assert not np.array_equal(a.sweep.points_sensor, c.sweep.points_sensor)
    face = a.points_map[(a.material == Material.BUILDING) & (np.abs(a.points_map[:, 1]) < 1.0)]
    assert 0.012 < float(np.std(face[:, 0])) < 0.03
    assert a.sweep.points_sensor.dtype == np.float32 and a.sweep.ring is not None
    assert float(a.sweep.points_sensor[:, 2].min()) == pytest.approx(-1.9, abs=0.1)  # the road, 1.9 m below


def test_dropout_and_range_limit() -> None:
    cfg = LidarConfig(beams=32, dropout=0.2)
    _, res = cast(flat_scene(size_m=400.0), cfg)
    n_ground_rays = 0
    lidar = Lidar(cfg)
    for e in cfg.elevations_rad:
        if e < 0 and cfg.mount_xyz_m[2] / math.tan(-e) < 50:
            n_ground_rays += cfg.n_azimuth
    near = np.hypot(res.points_map[:, 0], res.points_map[:, 1]) < 50
    assert 0.7 < near.sum() / n_ground_rays < 0.9
    assert float(np.linalg.norm(res.sweep.points_sensor, axis=1).max()) <= cfg.max_range_m + 0.1
    assert lidar.dirs_sensor.shape == (cfg.beams * cfg.n_azimuth, 3)
