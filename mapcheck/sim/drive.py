"""A simulated drive: the ego on its planned route in traffic, its sensors, and the tick loop writing the log.

The ego follows ``RoutePlanner`` (``mapcheck.sim.route``) and is stepped with the traffic (``mapcheck.sim.traffic``)
by the same rules (IDM, stop lines, lights), its acceleration clipped to ``DriveConfig.accel_limit_mps2``. Every
tick (``tick_hz``) writes the localized pose (drift from ``mapcheck.sim.tracking``); lidar, tracks (``Tracker``)
and GNSS come every ``tick_hz / lidar_hz`` ticks, camera layers every ``tick_hz / camera_hz``; all stamps are
tick times. ``SceneWindow`` keeps the static scene around the ego.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import LineString

from mapcheck.errors import ConfigError
from mapcheck.geo import SE3
from mapcheck.hdmap.model import HDMap
from mapcheck.logs.types import GnssFix, PoseSample
from mapcheck.logs.writer import LogWriter
from mapcheck.sim.camera import Camera, CameraConfig
from mapcheck.sim.camera_images import CameraRig, CameraRigConfig, rig_config, scene_boxes_now
from mapcheck.sim.lanes import LaneGraph, LanePath
from mapcheck.sim.lidar import LIDAR_PROFILES, Lidar, LidarConfig, Obstacles, ground_height
from mapcheck.sim.raster import rasterize
from mapcheck.sim.route import RoutePlanner
from mapcheck.sim.scene import Material, Scene
from mapcheck.sim.tracking import _OU, Tracker
from mapcheck.sim.traffic import TrafficSim, Vehicle
from mapcheck.typing import FloatArray

EGO_REAR_AXLE_M = 1.4  # base_link (rear axle) behind the ego's box centre
STAMP0_NS = 1_700_000_000_000_000_000  # log time of the first tick (fixed, so logs are reproducible)


@dataclass(frozen=True)
class DriveConfig:
    """Everything a drive depends on besides the world."""

    duration_s: float = 60.0
    seed: int = 0
    passes: int = 1
    beams: int = 32
    fmt: str = "mcap"
    tick_hz: int = 20
    lidar_hz: int = 10
    camera_hz: int = 5
    v_max_mps: float = 15.0
    accel_limit_mps2: float = 3.0
    start_speed_mps: float = 8.0
    n_vehicles: int = -1  # traffic around the ego; -1: from the world's demand (12 without a world)
    n_pedestrians: int = -1  # -1: from the world's demand (8 without a world)
    loc_noise_m: float = 0.05  # localization drift (std), smooth over loc_noise_tau_s
    loc_noise_yaw_rad: float = 0.002
    loc_noise_tau_s: float = 20.0
    gnss_noise_m: float = 0.5
    track_range_m: float = 60.0
    track_miss: float = 0.05
    track_id_switch: float = 0.005  # per detection
    segment_gap_s: float = 1.0  # log time skipped when the lanes end and a new segment starts
    lidar: LidarConfig | None = None
    lidar_profile: str | None = None  # a LIDAR_PROFILES name (its sensor seeded with ``seed``); ``lidar`` wins
    camera: CameraConfig | None = None
    camera_images: str = "none"  # none | front | ring: JPEG images + CameraInfo (mapcheck.sim.camera_images)
    camera_images_hz: int = 10  # must divide lidar_hz (images are rendered on lidar ticks)
    camera_rig: CameraRigConfig | None = None  # the full rig (sizes, mounts, quality); wins over camera_images
    ground_layers: bool = True  # the ready-made BEV layers on /perception/ground/* (mapcheck.sim.camera)

    def __post_init__(self) -> None:
        if not 0 < self.duration_s <= 24 * 3600:
            raise ConfigError(f"drive duration must be in (0, 86400] s, got {self.duration_s}")
        if not 0.0 <= self.loc_noise_m <= 10.0:
            raise ConfigError(f"localization noise must be 0..10 m, got {self.loc_noise_m}")
        if self.passes < 1:
            raise ConfigError(f"--passes must be >= 1, got {self.passes}")
        if self.beams not in (32, 64, 128) and self.lidar is None:
            raise ConfigError(f"--beams must be 32, 64 or 128, got {self.beams}")
        if self.lidar_profile is not None and self.lidar_profile not in LIDAR_PROFILES:
            raise ConfigError(f"unknown lidar profile {self.lidar_profile!r}",
                              hint=f"use one of {', '.join(LIDAR_PROFILES)}")
        for rate in (self.lidar_hz, self.camera_hz):
            if rate <= 0 or self.tick_hz % rate:
                raise ConfigError(f"sensor rate {rate} Hz must divide tick_hz {self.tick_hz}")
        rig_config(self.camera_images, self.camera_images_hz, self.camera_rig, self.lidar_hz)  # checks them

    @property
    def lidar_config(self) -> LidarConfig:
        """The lidar model in use."""
        if self.lidar is None and self.lidar_profile is not None:
            return replace(LIDAR_PROFILES[self.lidar_profile], seed=self.seed)
        return self.lidar or LidarConfig(beams=self.beams)


@dataclass
class DriveSummary:
    """What a drive did: JSON-ready facts plus the true ego trace (t, x, y, yaw, v, a, segment) per tick."""

    out: str
    format: str
    duration_s: float
    distance_m: float
    messages: dict[str, int]
    stop_lines_passed: list[int]
    crossings: list[tuple[float, int, str]]  # (t_s, stop line id, rule: sign | light) as the ego's front passed
    full_stops: int
    passes_done: int  # crossings of the focus intersection's stop lines
    focus_intersection: str
    segments: int  # drive segments (a new one starts after a 1 s gap where the lanes end)
    standing_s: float = 0.0  # simulated time the ego stood still (v < 0.05 m/s)
    lines_within_10m: list[int] = field(default_factory=list)  # stop lines the ego's rear axle came within 10 m of
    ego_trace: FloatArray = field(repr=False, default_factory=lambda: np.zeros((0, 7)))

    def to_json(self) -> dict[str, object]:
        """Facts for ``--json`` (without the trace)."""
        return {k: v for k, v in self.__dict__.items() if k != "ego_trace"}


def _place(ego: Vehicle, path: LanePath, cfg: DriveConfig) -> None:
    """Put the ego at the start of a new segment's path."""
    ego.path, ego.s_m, ego.v_mps, ego.accel_mps2 = path, 3.0 + EGO_REAR_AXLE_M, _start_speed(path, cfg), 0.0
    ego.next_stop, ego.released = _first_stop(path), False
    ego.stopped_since_s = ego.ready_since_s = math.nan


def _first_stop(path: LanePath) -> int:
    """Index of the first stop line still ahead of a front bumper at the start (lines under it are skipped)."""
    front = 3.0 + EGO_REAR_AXLE_M + 2.3
    return sum(1 for s, _ in path.stops if s <= front + 0.5)


def _start_speed(path: LanePath, cfg: DriveConfig) -> float:
    """The configured start speed, or less where the first stop line is too close to halt comfortably."""
    front = 3.0 + EGO_REAR_AXLE_M + 2.3
    room = min([s - front - 1.1 for s, _ in path.stops if s > front] + [path.length_m - front - 1.0])
    return float(min(cfg.start_speed_mps, math.sqrt(2 * 1.5 * max(room, 0.0))))


def _ego_vehicle(path: LanePath, cfg: DriveConfig) -> Vehicle:
    return Vehicle(0, path, 3.0 + EGO_REAR_AXLE_M, _start_speed(path, cfg), v_max_mps=cfg.v_max_mps, a_max=2.0,
                   b_comf=2.0, b_max=cfg.accel_limit_mps2, headway_s=1.5, next_stop=_first_stop(path),
                   rng_dwell_s=1.5)


def _agent_rows(traffic: TrafficSim, t_s: float) -> tuple[FloatArray, list[int], list[int], FloatArray]:
    """Tracker rows (x, y, yaw, vx, vy, length, width), ids, labels and heights of all traffic agents."""
    rows: list[list[float]] = []
    ids: list[int] = []
    labels: list[int] = []
    heights: list[float] = []
    for v in traffic.vehicles:
        x, y, yaw = v.path.pose_at(v.s_m)
        rows.append([x, y, yaw, v.v_mps * math.cos(yaw), v.v_mps * math.sin(yaw), v.length_m, v.width_m])
        ids.append(v.id)
        labels.append(v.label)
        heights.append(v.height_m)
    for p in traffic.pedestrians:
        x, y, yaw = p.pose()
        vx, vy = p.velocity(t_s)
        rows.append([x, y, yaw, vx, vy, 0.5, 0.6])
        ids.append(p.id)
        labels.append(5)
        heights.append(1.75)
    return np.array(rows, dtype=np.float64).reshape(-1, 7), ids, labels, np.array(heights)


Bounds = tuple[float, float, float, float]


class SceneWindow:
    """The static scene around the ego.

    One fixed Scene, or windows rasterized on demand by ``make(bounds)``: ``half_m`` around the ego, renewed when
    the ego comes within ``renew_m`` of an edge that is not the world's.
    """

    def __init__(self, scene: Scene | Callable[[Bounds], Scene], world_bounds: Bounds | None = None,
                 half_m: float = 260.0, renew_m: float = 140.0) -> None:
        self._make = None if isinstance(scene, Scene) else scene
        self._world = world_bounds
        self.half_m, self.renew_m = half_m, renew_m
        self._bounds: Bounds | None = None
        self.scene: Scene | None = scene if isinstance(scene, Scene) else None
        self.obstacles = Obstacles(self.scene.boxes, self.scene.cylinders) if self.scene is not None else None
        self.renewals = 0

    def at(self, xy: FloatArray) -> tuple[Scene, Obstacles]:
        """The scene (and its obstacle index) valid around ``xy``."""
        if self._make is not None and self._stale(xy):
            h = self.half_m
            nb = (float(xy[0]) - h, float(xy[1]) - h, float(xy[0]) + h, float(xy[1]) + h)
            if self._world is not None:
                w = self._padded()
                nb = (max(nb[0], w[0]), max(nb[1], w[1]), min(nb[2], w[2]), min(nb[3], w[3]))
            self.scene = self._make(nb)
            self.obstacles = Obstacles(self.scene.boxes, self.scene.cylinders)
            self._bounds = nb
            self.renewals += 1
        assert self.scene is not None and self.obstacles is not None
        return self.scene, self.obstacles

    def _padded(self) -> Bounds:
        assert self._world is not None
        w = self._world
        return (w[0] - 50.0, w[1] - 50.0, w[2] + 50.0, w[3] + 50.0)

    def _stale(self, xy: FloatArray) -> bool:
        b = self._bounds
        if b is None:
            return True
        w = self._padded() if self._world is not None else (math.nan,) * 4
        # distance to each window edge that is not also the world's edge
        d = [xy[0] - b[0] if b[0] != w[0] else math.inf, b[2] - xy[0] if b[2] != w[2] else math.inf,
             xy[1] - b[1] if b[1] != w[1] else math.inf, b[3] - xy[1] if b[3] != w[3] else math.inf]
        return min(d) < self.renew_m


# long: the per-tick order of the simulation (control, traffic, sensors, log writes) reads best in one loop
def drive(hdmap: HDMap, scene: Scene | SceneWindow, out: Path, config: DriveConfig,
          pedestrian_paths: list[FloatArray] | None = None,
          progress: Callable[[float], None] | None = None) -> DriveSummary:
    """Simulate a drive through ``scene`` on the lanes of ``hdmap`` and write the log to ``out``."""
    cfg = config
    window = scene if isinstance(scene, SceneWindow) else SceneWindow(scene)
    rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(cfg.seed).spawn(6)]
    graph = LaneGraph.from_map(hdmap, cfg.seed)
    planner = RoutePlanner(graph, rngs[0], cfg.passes)
    traffic = TrafficSim(graph, rngs[1], pedestrian_paths, cfg.n_vehicles if cfg.n_vehicles >= 0 else 12,
                         cfg.n_pedestrians if cfg.n_pedestrians >= 0 else 8)
    ego = _ego_vehicle(planner.start(), cfg)
    traffic.ego = ego
    x0, y0, _ = ego.path.pose_at(ego.s_m)
    traffic.populate(np.array([x0, y0]), initial=True)
    lidar, camera = Lidar(cfg.lidar_config), Camera(cfg.camera)
    rig_cfg = rig_config(cfg.camera_images, cfg.camera_images_hz, cfg.camera_rig, cfg.lidar_hz)
    rig = CameraRig(rig_cfg, cfg.seed) if rig_cfg is not None else None
    dt = 1.0 / cfg.tick_hz
    loc = _OU(rngs[2], np.array([cfg.loc_noise_m, cfg.loc_noise_m, cfg.loc_noise_yaw_rad]), cfg.loc_noise_tau_s, dt)
    gnss_bias = _OU(rngs[3], np.array([0.6, 0.6]) * cfg.gnss_noise_m, 30.0, 1.0 / cfg.lidar_hz)
    tracker = Tracker(rngs[4], cfg.track_range_m, cfg.track_miss, cfg.track_id_switch)
    sensor_rng = rngs[5]
    georef = hdmap.frame.georeferenced
    n_ticks = int(round(cfg.duration_s * cfg.tick_hz))
    lidar_every, cam_every = cfg.tick_hz // cfg.lidar_hz, cfg.tick_hz // cfg.camera_hz
    trace = np.zeros((n_ticks + 1, 7))
    gap_ns = 0  # log time skipped between segments
    at_end_since = math.nan
    passed: list[int] = []
    crossings: list[tuple[float, int, str]] = []
    full_stops = 0
    was_stopped = False
    with LogWriter(out, cfg.fmt) as w:
        w.write_static_tf(STAMP0_NS, "base_link", "lidar", lidar.config.base_T_sensor)
        w.write_static_tf(STAMP0_NS, "base_link", "camera", camera.config.base_T_sensor)
        if rig is not None:
            rig.write_static(w, STAMP0_NS)
        for k in range(n_ticks + 1):
            t = k * dt
            if ego.path.closed and ego.v_mps < 0.05 and ego.path.length_m - ego.front_s_m < 3.0:
                at_end_since = t if math.isnan(at_end_since) else at_end_since
                if t - at_end_since >= 1.0:  # the segment is over: the next starts elsewhere after a gap
                    _place(ego, planner.start(), cfg)
                    gap_ns += int(round(cfg.segment_gap_s * 1e9))
                    at_end_since = math.nan
            stamp = STAMP0_NS + gap_ns + int(round(t * 1e9))
            while ego.path.length_m - ego.s_m < 200.0 and not ego.path.closed:
                planner.extend(ego.path)
            if k:
                n_before = ego.next_stop
                traffic.step(t, dt)
                for i in range(n_before, ego.next_stop):
                    ctrl = ego.path.stops[i][1]
                    passed.append(ctrl.stop_line_id)
                    crossings.append((t, ctrl.stop_line_id, ctrl.kind))
            bx, by, byaw = ego.path.pose_at(ego.s_m - EGO_REAR_AXLE_M)
            scene_now, static = window.at(np.array([bx, by]))
            bz = float(ground_height(scene_now, np.array([[bx, by]]))[0][0])
            trace[k] = (t, bx, by, byaw, ego.v_mps, ego.accel_mps2 if k else 0.0, planner.segments)
            stopped = ego.v_mps < 0.05
            full_stops += int(stopped and not was_stopped)
            was_stopped = stopped
            map_T_base = _se3(bx, by, bz, byaw)
            e = loc.step()
            vel = np.array([ego.v_mps * math.cos(byaw), ego.v_mps * math.sin(byaw), 0.0])
            w.write_pose(PoseSample(stamp, _se3(bx + e[0], by + e[1], bz, byaw + e[2]), "odometry", vel))
            if k % lidar_every:
                continue
            rows, ids, labels, heights = _agent_rows(traffic, t)
            dyn = _boxes(scene_now, rows, heights, labels)
            res = lidar.cast(scene_now, static, map_T_base.compose(lidar.config.base_T_sensor), sensor_rng, stamp, dyn)
            w.write_lidar(res.sweep)
            w.write_tracks(tracker.observe(stamp, t, np.array([bx, by]), rows, ids, labels,
                                           res.dynamic_hits.astype(np.float64)))
            if georef:
                b = gnss_bias.step()
                xy = np.array([[bx + b[0], by + b[1]]]) + sensor_rng.normal(0.0, 0.8 * cfg.gnss_noise_m, (1, 2))
                lon, lat = hdmap.frame.to_wgs84(xy)[0]
                w.write_gnss(GnssFix(stamp, float(lat), float(lon), bz + float(sensor_rng.normal(0, 1.0)), 0,
                                     cfg.gnss_noise_m))
            if k % cam_every == 0:  # observed even when not written: the other sensors' noise stays the same
                for layer in camera.observe(scene_now, static, map_T_base, sensor_rng, stamp, dyn):
                    if cfg.ground_layers:
                        w.write_ground(layer)
            if rig is not None and k % (cfg.tick_hz // rig.config.hz) == 0:
                rig.write(w, stamp, scene_now, map_T_base, scene_boxes_now(scene_now, dyn), ego.v_mps)
            if progress is not None:
                progress(t)
        counts = dict(w.counts)
    same = np.diff(trace[:, 6]) == 0
    dist = float(np.sum(np.hypot(np.diff(trace[:, 1]), np.diff(trace[:, 2]))[same]))
    focus_passes = sum(1 for _, sl, _ in crossings if sl in planner.focus_stop_lines)
    standing_s = float(np.sum(trace[:, 4] < 0.05)) * dt
    return DriveSummary(str(out), cfg.fmt, cfg.duration_s, dist, counts, passed, crossings, full_stops,
                        focus_passes, planner.focus, planner.segments, round(standing_s, 2),
                        lines_near_trace(hdmap, trace[:, 1:3], 10.0), trace)


def lines_near_trace(hdmap: HDMap, xy_m: FloatArray, within_m: float) -> list[int]:
    """Ids of the map's stop lines that some point of ``xy_m`` (map frame) comes within ``within_m`` of."""
    pts = shapely.points(xy_m)
    return [sl.id for sl in hdmap.stop_line_list()
            if len(xy_m) and float(np.min(shapely.distance(pts, LineString(sl.xy_m)))) <= within_m]


def _se3(x: float, y: float, z: float, yaw: float) -> SE3:
    c, s = math.cos(yaw), math.sin(yaw)
    return SE3(np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]), np.array([x, y, z]))


def _boxes(scene: Scene, rows: FloatArray, heights: FloatArray, labels: list[int]) -> FloatArray:
    """Scene box rows (cx, cy, yaw, length, width, z_min, z_max, material) of the traffic agents."""
    if len(rows) == 0:
        return np.zeros((0, 8))
    z = ground_height(scene, rows[:, :2])[0]
    mat = np.where(np.array(labels) == 5, int(Material.PEDESTRIAN), int(Material.VEHICLE))
    return np.column_stack([rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 5], rows[:, 6], z, z + heights, mat])


def simulate_drive(world_dir: str | Path, out: str | Path, config: DriveConfig,
                   progress: Callable[[float], None] | None = None) -> DriveSummary:
    """Drive through a world made by ``mapcheck simulate world`` (DIR/world.json + DIR/map.osm)."""
    from mapcheck.hdmap import load_map
    from mapcheck.sim.world import load_world

    d = Path(world_dir)
    world = load_world(d)
    map_path = d / "map.osm" if d.is_dir() else d.parent / "map.osm"
    hdmap = load_map(map_path)
    area_km2 = max((world.bounds_m[2] - world.bounds_m[0]) * (world.bounds_m[3] - world.bounds_m[1]) / 1e6, 1e-3)
    local_km2 = math.pi * 0.16**2  # traffic lives within ~160 m of the ego
    demand = world.traffic_demand
    n_veh = int(np.clip(round(demand.vehicles / area_km2 * local_km2), 4, 30))
    n_ped = int(np.clip(round(demand.pedestrians / area_km2 * local_km2), 0, 20))
    cfg = replace(config, n_vehicles=n_veh if config.n_vehicles < 0 else config.n_vehicles,
                  n_pedestrians=n_ped if config.n_pedestrians < 0 else config.n_pedestrians)
    window = SceneWindow(lambda b: rasterize(world, 0.1, b), world.bounds_m)
    paths = [np.asarray(c.xy_m, dtype=np.float64) for c in world.crosswalk_paths]
    return drive(hdmap, window, Path(out), cfg, paths, progress)
