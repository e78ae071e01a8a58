"""Lidar profiles and the calibrated realism: beam tables, the unchanged default, intensities, dropout, paint
contrast, rough ground, kerb faces, vehicle clearance, determinism and `simulate drive --lidar`."""

from __future__ import annotations

import math
from functools import cache
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from mapcheck.cli import main
from mapcheck.commands.simulate_drive import LIDAR_PROFILE_NAMES
from mapcheck.errors import ConfigError
from mapcheck.geo import SE2, SE3
from mapcheck.logs.msgs import SIM_TOPICS
from mapcheck.logs.pointcloud import decode_pointcloud2
from mapcheck.sim.drive import DriveConfig
from mapcheck.sim.lidar import LIDAR_PROFILES, Lidar, LidarConfig, LidarResult, Obstacles
from mapcheck.sim.lidar_realism import VLP32C_DEG, RealismParams, markov_dropout
from mapcheck.sim.scene import Material, Scene

RES = 0.1
KERB_Y = 6.0  # a 12 cm kerb up to a concrete sidewalk, left of the sensor


@cache
def scene(size_m: float = 120.0, band_x: tuple[float, float] | None = None, kerb: bool = False) -> Scene:
    n = int(size_m / RES)
    material = np.full((n, n), Material.ASPHALT, np.uint8)
    paint = np.zeros((n, n), np.uint8)
    z = np.zeros((n, n), np.float32)
    origin = np.array([-size_m / 2, -size_m / 2])
    if band_x is not None:
        paint[:, int((band_x[0] - origin[0]) / RES):int((band_x[1] - origin[0]) / RES)] = 255
    if kerb:
        r0 = int((KERB_Y - origin[1]) / RES)
        material[r0:, :], z[r0:, :] = Material.CONCRETE, 0.12
    return Scene(origin, RES, material, paint, z, np.zeros((0, 8)), np.zeros((0, 5)))


def cast(sc: Scene, cfg: LidarConfig, seed: int = 0, dynamic: np.ndarray | None = None) -> LidarResult:
    lidar = Lidar(cfg)
    pose = SE3.from_se2(SE2(0.0, 0.0, 0.0)).compose(cfg.base_T_sensor)
    return lidar.cast(sc, Obstacles(sc.boxes, sc.cylinders), pose, np.random.default_rng(seed), 7, dynamic)


def test_vlp32c_table_and_profiles() -> None:
    assert len(VLP32C_DEG) == 32 and VLP32C_DEG[0] == -25.0 and VLP32C_DEG[-1] == 15.0
    assert np.all(np.diff(VLP32C_DEG) > 0)
    assert np.sum(np.abs(np.array(VLP32C_DEG)) <= 1.0) >= 7  # dense near the horizon
    vlp = LIDAR_PROFILES["vlp32c"]
    assert vlp.realism == "calibrated" and vlp.beams == 32
    assert np.allclose(vlp.elevations_rad, np.radians(VLP32C_DEG))
    assert LIDAR_PROFILES["vlp32c-ideal"].realism == "ideal"
    for name, beams, lo, hi in (("hdl64", 64, -24.9, 2.0), ("pandar128", 128, -25.0, 15.0)):
        e = np.degrees(LIDAR_PROFILES[name].elevations_rad)
        assert e.size == beams and np.all(np.diff(e) > 0)
        assert e[0] == pytest.approx(lo) and e[-1] == pytest.approx(hi)
    assert tuple(LIDAR_PROFILES) == LIDAR_PROFILE_NAMES  # the CLI's numpy-free copy of the names


def test_the_default_lidar_is_unchanged() -> None:
    cfg = LidarConfig()
    assert cfg.realism == "ideal" and cfg.elevations_deg is None
    assert np.array_equal(cfg.elevations_rad, np.radians(np.linspace(-25, 15, 32)))
    assert DriveConfig().lidar_config == cfg == LIDAR_PROFILES["even-32"]
    assert DriveConfig(beams=64).lidar_config == LIDAR_PROFILES["even-64"]
    assert Lidar(cfg).realism is None
    assert DriveConfig(seed=7, lidar_profile="vlp32c").lidar_config.seed == 7


def test_config_errors() -> None:
    with pytest.raises(ConfigError):
        LidarConfig(beams=16, elevations_deg=VLP32C_DEG)
    with pytest.raises(ConfigError):
        LidarConfig(beams=2, elevations_deg=(1.0, -1.0))
    with pytest.raises(ConfigError):
        LidarConfig(realism="photoreal")
    with pytest.raises(ConfigError):
        DriveConfig(lidar_profile="vlp16")


def test_calibrated_intensities_are_integers_in_0_255_and_deterministic() -> None:
    a = cast(scene(band_x=(10.0, 10.5)), LIDAR_PROFILES["vlp32c"], seed=3)
    b = cast(scene(band_x=(10.0, 10.5)), LIDAR_PROFILES["vlp32c"], seed=3)
    i = a.sweep.intensity
    assert i.dtype == np.float32 and np.array_equal(i, np.rint(i))
    assert i.min() >= 0 and i.max() <= 255
    assert np.array_equal(i, b.sweep.intensity) and np.array_equal(a.sweep.points_sensor, b.sweep.points_sensor)


def test_dropout_is_clustered_and_4_to_12_percent_on_a_flat_road() -> None:
    cfg = LIDAR_PROFILES["vlp32c"]
    res = cast(scene(), cfg, seed=1)
    lidar = Lidar(cfg)
    d = lidar.dirs_sensor
    with np.errstate(divide="ignore"):
        s = np.where(d[:, 2] < -1e-4, cfg.mount_xyz_m[2] / -d[:, 2], np.inf) * np.hypot(d[:, 0], d[:, 1])
    road = ((s > 3.0) & (s < 40.0)).reshape(cfg.beams, cfg.n_azimuth)
    p = res.sweep.points_sensor.astype(np.float64)
    col = np.rint(np.arctan2(p[:, 1], p[:, 0]) / (2 * math.pi / cfg.n_azimuth)).astype(np.int64) % cfg.n_azimuth
    returned = np.zeros_like(road)
    returned[np.asarray(res.sweep.ring), col] = True
    miss = road & ~returned
    share = miss.sum() / road.sum()
    runs = (miss & ~np.roll(miss, 1, axis=1)).sum()
    assert 0.04 <= share <= 0.12
    assert miss.sum() / runs > 1.5
    ideal = cast(scene(), LIDAR_PROFILES["vlp32c-ideal"], seed=1)
    assert ideal.sweep.points_sensor.shape[0] > res.sweep.points_sensor.shape[0]


def test_markov_dropout_share_and_runs() -> None:
    params = RealismParams()
    lost = markov_dropout(np.random.default_rng(0), 200_000, params)
    expected = params.bad_share * params.drop_bad + (1 - params.bad_share) * params.drop_good
    assert lost.mean() == pytest.approx(expected, rel=0.15)
    starts = lost & ~np.concatenate([[False], lost[:-1]])
    assert lost.sum() / starts.sum() > 1.5


def _contrast(res: LidarResult, band: tuple[float, float]) -> float:
    p, inten = res.points_map, res.sweep.intensity
    r = np.hypot(p[:, 0], p[:, 1])
    front = (np.abs(p[:, 1]) < 6.0) & (res.material == Material.ASPHALT)
    on = front & (p[:, 0] > band[0] + 0.05) & (p[:, 0] < band[1] - 0.05)
    off = front & (np.abs(r - 10.25) < 2.0) & ~((p[:, 0] > band[0] - 0.2) & (p[:, 0] < band[1] + 0.2))
    assert on.sum() >= 10 and off.sum() >= 30
    return float(np.median(inten[on]) / np.median(inten[off]))


def test_paint_contrast_is_lower_under_calibrated_realism() -> None:
    band = (10.0, 10.5)
    ideal = _contrast(cast(scene(band_x=band), LIDAR_PROFILES["vlp32c-ideal"]), band)
    calibrated = [_contrast(cast(scene(band_x=band), LidarConfig(**{**_kw("vlp32c"), "seed": s})), band)
                  for s in range(3)]
    assert ideal > 7.0
    assert all(c < 0.5 * ideal for c in calibrated)
    assert max(calibrated) < 3.0


def _kw(profile: str) -> dict[str, object]:
    c = LIDAR_PROFILES[profile]
    return {"beams": c.beams, "elevations_deg": c.elevations_deg, "realism": c.realism}


def test_ground_is_rough_under_calibrated_and_exactly_flat_under_ideal() -> None:
    def ground_z(res: LidarResult) -> np.ndarray:
        p = res.points_map
        r = np.hypot(p[:, 0], p[:, 1])
        return p[(r > 5.0) & (r < 15.0) & (res.material == Material.ASPHALT), 2]

    flat = ground_z(cast(scene(), LidarConfig(**{**_kw("vlp32c-ideal"), "range_noise_m": 0.0})))
    assert flat.size > 1000 and np.all(np.abs(flat) < 1e-6)
    rough = ground_z(cast(scene(), LIDAR_PROFILES["vlp32c"]))
    mad = 1.4826 * np.median(np.abs(rough - np.median(rough)))
    assert 0.008 < mad < 0.05


def test_kerb_faces_return_points_without_a_phantom_ledge() -> None:
    def near_kerb(res: LidarResult) -> tuple[float, int]:
        p = res.points_map
        zone = (np.abs(p[:, 1] - KERB_Y) < 0.3) & (np.abs(p[:, 0]) < 20.0)
        mid = (p[:, 2] > 0.03) & (p[:, 2] < 0.09)
        ledge = (p[:, 1] < KERB_Y - 0.15) & (p[:, 2] > 0.09) & (np.abs(p[:, 0]) < 20.0)
        return float(np.mean(mid[zone])), int(ledge.sum())

    ideal_mid, ideal_ledge = near_kerb(cast(scene(kerb=True), LIDAR_PROFILES["vlp32c-ideal"]))
    mid, ledge = near_kerb(cast(scene(kerb=True), LIDAR_PROFILES["vlp32c"]))
    assert ideal_mid < 0.02 and ideal_ledge > 0  # today: the face returns nothing, a ledge floats on the road
    assert 0.1 < mid < 0.5 and ledge == 0


def test_vehicles_keep_a_ground_clearance() -> None:
    car = np.array([[1.0, 4.85, 0.0, 4.6, 1.9, 0.0, 1.5, Material.VEHICLE]])  # its side 3.9 m left of the lidar
    low = {}
    for name in ("vlp32c-ideal", "vlp32c"):
        res = cast(scene(), LIDAR_PROFILES[name], dynamic=car)
        veh = res.points_map[res.material == Material.VEHICLE]
        assert veh.shape[0] > 50 and res.dynamic_hits[0] > 50
        low[name] = float(veh[:, 2].min())
    assert low["vlp32c-ideal"] < 0.12 and low["vlp32c"] > 0.15  # the lowest beam passes under the car


def test_simulate_drive_with_a_lidar_profile(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    world = tmp_path / "world"
    assert main(["simulate", "world", "--seed", "2", "--size", "200", "--out", str(world)]) == 0
    log = tmp_path / "drive.mcap"
    rc = main(["simulate", "drive", str(world), "--duration", "0.3", "--seed", "4", "--out", str(log),
               "--lidar", "vlp32c", "--vehicles", "2", "--quiet"])
    err = capsys.readouterr().err
    if rc != 0 and "none reachable from another" in err:
        pytest.xfail(f"the loaded map has no routable controlled approach: {err.strip()}")
    assert rc == 0, err
    with AnyReader([log]) as reader:
        conns = [c for c in reader.connections if c.topic == SIM_TOPICS["lidar"][0]]
        conn, _, raw = next(iter(reader.messages(connections=conns)))
        sweep = decode_pointcloud2(reader.deserialize(raw, conn.msgtype))
    assert sweep.points_sensor.shape[0] > 1000 and np.array_equal(sweep.intensity, np.rint(sweep.intensity))
    rc = main(["simulate", "drive", str(world), "--duration", "0.3", "--seed", "4", "--out", str(tmp_path / "x.mcap"),
               "--lidar", "vlp32c", "--beams", "64"])
    assert rc == 2 and not (tmp_path / "x.mcap").exists()
