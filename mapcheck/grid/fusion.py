"""Holistic grid fusion (the paper's input parameterization): SensorFrames in, GridFrames out.

``Fuser.update`` integrates every sweep, camera layer and track update into a world-fixed rolling accumulator
(:mod:`mapcheck.grid.accumulator`); ``Fuser.snapshot`` crops it into the vehicle-centred GridSpec grid as a
(C, H, W) float32 tensor whose channels are ``CHANNELS`` (units and ranges: docs/grid.md).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np

from mapcheck.config import Config
from mapcheck.errors import InputError
from mapcheck.geo import SE3
from mapcheck.grid.accumulator import WorldLayers
from mapcheck.grid.camera import (
    CAMERA_LAYERS,
    SEMANTIC_CHANNELS,
    LayerPrep,
    integrate_ground_layer,
    integrate_layer_prep,
    prepare_ground_layer,
)
from mapcheck.grid.camera_ground import SweepGround
from mapcheck.grid.camera_images import ImageParams, image_layers
from mapcheck.grid.lidar import LIDAR_LAYERS, LidarIntegrator, LidarParams
from mapcheck.grid.spec import GridSpec, WorldGrid, grid_spec_for
from mapcheck.grid.tracking import LidarTracker, TrackerParams, cluster_obstacles
from mapcheck.grid.traffic import TRAFFIC_LAYERS, TrafficHistory, TrafficParams
from mapcheck.logs.types import GroundLayer, SensorFrame, TrackedObjects
from mapcheck.typing import Float32Array

CHANNELS: tuple[str, ...] = (
    "occupancy",
    "intensity",
    "elevation",
    "markings",
    "semantics_road",
    "semantics_sidewalk",
    "semantics_grass",
    "traffic_cos",
    "traffic_sin",
    "traffic_density",
)

SEMANTIC_LAYERS = tuple(name for name, _ in SEMANTIC_CHANNELS)  # accumulator layers of semantics_road, ...

# Which validity flag covers which channels.
CHANNEL_GROUPS: dict[str, tuple[str, ...]] = {
    "lidar": ("occupancy", "intensity", "elevation"),
    "camera": ("markings", "semantics_road", "semantics_sidewalk", "semantics_grass"),
    "tracks": ("traffic_cos", "traffic_sin", "traffic_density"),
}


# Fuser.channel_frames keys: all frames, then the frames with a used sweep, with any ground layer, with each one,
# with the log's tracks and with lidar-derived tracks.
CHANNEL_INPUTS: tuple[str, ...] = ("frames", "lidar", "camera", "markings", "semantics", "tracks", "derived_tracks")


@dataclass(frozen=True)
class GridFrame:
    """One vehicle-centred grid: ``grid`` (C, H, W) float32 with ``channels`` names, at ``stamp_ns``.

    ``map_T_ego`` is the planar ego pose (yaw only, z kept) the crop used; ``valid[group]`` says whether that
    channel group (lidar, camera, tracks) had data (its channels are zero when not); ``tracks_derived`` is True
    when the traffic channels come from lidar-derived tracks.
    """

    stamp_ns: int
    grid: Float32Array
    channels: tuple[str, ...]
    valid: dict[str, bool]
    spec: GridSpec
    map_T_ego: SE3
    tracks_derived: bool = False

    def __post_init__(self) -> None:
        want = (len(self.channels), *self.spec.shape)
        if self.grid.shape != want or self.grid.dtype != np.float32:
            raise ValueError(f"grid must be float32 {want}, got {self.grid.dtype} {self.grid.shape}")

    def channel(self, name: str) -> Float32Array:
        """One (H, W) channel by name."""
        if name not in self.channels:
            raise InputError(f"no channel {name!r}", hint=f"channels: {', '.join(self.channels)}")
        return np.asarray(self.grid[self.channels.index(name)], dtype=np.float32)


@dataclass(frozen=True)
class FusionParams:
    """Everything the fuser is tuned by; ``from_config`` takes the [grid] section's values."""

    lidar: LidarParams = field(default_factory=LidarParams)
    traffic: TrafficParams = field(default_factory=TrafficParams)
    tracker: TrackerParams = field(default_factory=TrackerParams)
    recentre_m: float = 12.0
    max_pose_jump_m: float = 20.0
    camera: ImageParams = field(default_factory=ImageParams)
    # Camera images feed markings / semantics: "auto" where the frame has no ready-made layer of that name,
    # "only" always (ready-made layers ignored), "never" not at all.
    camera_images: str = "auto"

    @classmethod
    def from_config(cls, config: Config | None) -> FusionParams:
        """Defaults, overridden by config keys grid.occupancy_hit_logodds, ..._miss_logodds, traffic_decay_s."""
        if config is None:
            return cls()
        lidar = LidarParams(
            hit_logodds=float(config.get("grid", "occupancy_hit_logodds")),
            miss_logodds=float(config.get("grid", "occupancy_miss_logodds")),
        )
        traffic = TrafficParams(decay_s=float(config.get("grid", "traffic_decay_s")))
        return cls(lidar=lidar, traffic=traffic)


def spec_from_config(config: Config | None) -> GridSpec:
    """The GridSpec of a config's [grid] section (defaults when None): ``grid_spec_for`` without a checkpoint."""
    return grid_spec_for(config)


class Fuser:
    """Fuses SensorFrames into a rolling world accumulator and crops GridFrames from it."""

    def __init__(self, spec: GridSpec | None = None, config: Config | None = None, params: FusionParams | None = None):
        self.spec = spec if spec is not None else spec_from_config(config)
        self.params = params if params is not None else FusionParams.from_config(config)
        grid = WorldGrid.covering(self.spec, self.params.recentre_m)
        self.world = WorldLayers(grid, {**LIDAR_LAYERS, **CAMERA_LAYERS, **TRAFFIC_LAYERS}, self.params.recentre_m)
        self._lidar = LidarIntegrator(self.params.lidar)
        self._traffic = TrafficHistory(self.params.traffic)
        self._tracker = LidarTracker(self.params.tracker)
        self._valid = {"lidar": False, "camera": False, "tracks": False}
        self._log_tracks = False
        self._derived_used = False
        self._ground_stamps: dict[str, int] = {}
        self._prepared_stamps: dict[str, int] = {}  # prepare_frame's own (it may run in another process)
        self._tracks_stamp: int | None = None
        self._pose: SE3 | None = None
        self._stamp_ns: int | None = None
        self.n_frames = 0
        self.last_tracks: TrackedObjects | None = None
        # frames whose input had each kind of data (docs/grid.md): what a report says the log supplied
        self.channel_frames: dict[str, int] = dict.fromkeys(CHANNEL_INPUTS, 0)

    def update(self, frame: SensorFrame) -> None:
        """Integrate one frame: its sweep, new camera layers and new tracks (or lidar-derived tracks)."""
        xy = frame.map_T_base.translation[:2]
        anchor = self.anchor_m(frame.map_T_base)
        if self._pose is not None and np.linalg.norm(xy - self._pose.translation[:2]) > self.params.max_pose_jump_m:
            self.world.reset(anchor)  # the old content would be misplaced relative to the new pose
            self._ground_stamps.clear()
            self._tracker = LidarTracker(self.params.tracker)
            self._traffic = TrafficHistory(self.params.traffic)
        elif self._pose is None:
            self.world.reset(anchor)
        else:
            self.world.follow(anchor)
        self._pose, self._stamp_ns = frame.map_T_base, frame.stamp_ns
        self.n_frames += 1
        result = self._lidar.integrate(self.world, frame, frame.prepared.get("lidar"))
        if result.n_used > 0:
            self._valid["lidar"] = True
        preps = frame.prepared.get("images")
        if preps is None or any(p.resolution_m != self.world.grid.resolution_m for p in preps):
            preps = self._image_preps(frame)
        from_images = {p.name for p in preps if integrate_layer_prep(self.world, p)}
        self._valid["camera"] |= bool(from_images)
        self._count_inputs(frame, result.n_used > 0, from_images)
        for name, layer in frame.ground.items():
            if self.params.camera_images == "only":
                break
            if self._ground_stamps.get(name) == layer.stamp_ns:
                continue
            self._ground_stamps[name] = layer.stamp_ns
            if integrate_ground_layer(self.world, layer, frame.map_T_base, frame.prepared.get(f"ground:{name}")):
                self._valid["camera"] = True
        tracks = frame.tracks
        if tracks is not None:
            self._log_tracks = True
        elif not self._log_tracks and result.n_used > 0:
            det = cluster_obstacles(result.obstacle_cells, self.world.grid, self.params.tracker)
            tracks = self._tracker.update(frame.stamp_ns, det)
            self._derived_used = True
            self.channel_frames["derived_tracks"] += 1
        if tracks is not None:
            self._valid["tracks"] = True
            if tracks.stamp_ns != self._tracks_stamp:
                self._tracks_stamp = tracks.stamp_ns
                self._traffic.deposit(self.world, tracks, frame.map_T_base)
                self.last_tracks = tracks

    def _count_inputs(self, frame: SensorFrame, lidar_used: bool, from_images: set[str]) -> None:
        """Count the frame in ``channel_frames`` for each input it carries (derived tracks are counted in update)."""
        c = self.channel_frames
        ground = {} if self.params.camera_images == "only" else frame.ground
        c["frames"] += 1
        c["lidar"] += int(lidar_used)
        c["camera"] += int(bool(ground) or bool(from_images))
        for name in ("markings", "semantics"):
            c[name] += int(name in ground or name in from_images)
        c["tracks"] += int(frame.tracks is not None)

    def prepare_frame(self, frame: SensorFrame) -> SensorFrame:
        """``frame`` with the work that needs no accumulator done (``LogReplay.frames(prepare=...)``).

        That is the lidar's ground, heights and free space, and new camera layers warped onto the cell lattice.
        It may run in the replay process; ``update`` gives the same result with or without it.
        """
        prepared: dict[str, Any] = {**frame.prepared, "lidar": self._lidar.prepare(frame, self.world)}
        res = self.world.grid.resolution_m
        for name, layer in frame.ground.items():
            if self._prepared_stamps.get(name) != layer.stamp_ns:  # a repeated layer is skipped by update
                self._prepared_stamps[name] = layer.stamp_ns
                prepared[f"ground:{name}"] = prepare_ground_layer(layer, frame.map_T_base, res)
        prepared["images"] = self._image_preps(frame)  # LayerPreps only: no GroundLayer to confuse prefetch's cache
        return replace(frame, prepared=prepared)

    def image_layers(self, frame: SensorFrame) -> list[GroundLayer]:
        """The ground layers of the frame's camera images that feed the accumulator (``camera_images`` policy)."""
        mode = self.params.camera_images
        if mode == "never" or not frame.images:
            return []
        use = {"markings", "semantics"} if mode == "only" else {"markings", "semantics"} - set(frame.ground)
        if not use:
            return []
        ground = SweepGround.from_frame(frame)
        out = []
        for name in sorted(frame.images):
            layers = image_layers(frame.images[name], ground, self.params.camera, "semantics" in use)
            out += [g for g in layers if g.name in use]
        return out

    def _image_preps(self, frame: SensorFrame) -> list[LayerPrep]:
        res = self.world.grid.resolution_m
        preps = (prepare_ground_layer(g, frame.map_T_base, res) for g in self.image_layers(frame))
        return [p for p in preps if p is not None]

    def anchor_m(self, map_T_base: SE3) -> np.ndarray:
        """(2,) map x, y the accumulator follows: the centre of the vehicle grid (ahead of the ego)."""
        return np.asarray(map_T_base.to_se2().apply(self.spec.crop_center_ego[None, :])[0], dtype=np.float64)

    def snapshot(self) -> GridFrame:
        """Crop the accumulator into the vehicle grid at the latest pose."""
        if self._pose is None or self._stamp_ns is None:
            raise InputError("no frames were fused yet", hint="call Fuser.update with a SensorFrame first")
        pose2 = self._pose.to_se2()
        map_T_ego = SE3.from_se2(pose2, float(self._pose.translation[2]))
        spec, w = self.spec, self.world
        m = w.crop_matrix(spec, pose2)
        out = np.zeros((len(CHANNELS), *spec.shape), np.float32)
        ch = {name: i for i, name in enumerate(CHANNELS)}
        if self._valid["lidar"]:
            lo = w.crop("logodds", spec, m)
            out[ch["occupancy"]] = 1.0 / (1.0 + np.exp(-lo))
            s, n = w.crop("intensity_sum", spec, m), w.crop("intensity_count", spec, m)
            out[ch["intensity"]] = np.where(n > 1e-3, s / np.maximum(n, 1e-3), 0.0)
            out[ch["elevation"]] = w.crop("elevation_m", spec, m) / self.params.lidar.elevation_max_m
        if self._valid["camera"]:
            out[ch["markings"]] = w.crop("markings", spec, m)
            for layer, name in zip(SEMANTIC_LAYERS, CHANNEL_GROUPS["camera"][1:], strict=True):
                out[ch[name]] = w.crop(layer, spec, m)
        if self._valid["tracks"]:
            d, c, s_ = (w.crop(n_, spec, m) for n_ in ("traffic_d", "traffic_c", "traffic_s"))
            tr = self._traffic.channels(d, c, s_, self._stamp_ns, pose2.yaw_rad)
            out[ch["traffic_cos"]], out[ch["traffic_sin"]], out[ch["traffic_density"]] = tr
        np.clip(out, -1.0, 1.0, out=out)
        return GridFrame(
            stamp_ns=self._stamp_ns,
            grid=out,
            channels=CHANNELS,
            valid=dict(self._valid),
            spec=spec,
            map_T_ego=map_T_ego,
            tracks_derived=self._derived_used and not self._log_tracks,
        )


class _Replay(Protocol):
    def frames(self) -> Iterator[SensorFrame]: ...


def fuse_log(
    replay: _Replay | Iterable[SensorFrame],
    times_ns: Sequence[int] | None = None,
    every_n: int | None = None,
    spec: GridSpec | None = None,
    config: Config | None = None,
) -> Iterator[GridFrame]:
    """Fuse a replay (or any iterable of SensorFrames) and yield GridFrames.

    With ``times_ns`` (absolute log stamps, ascending) one grid per time, made from every frame stamped at or
    before it (times after the last frame get the final state); with ``every_n`` one grid after every n-th frame.
    """
    if (times_ns is None) == (every_n is None):
        raise InputError("fuse_log needs exactly one of times_ns or every_n")
    if every_n is not None and every_n < 1:
        raise InputError(f"every_n must be >= 1, got {every_n}")
    from mapcheck.logs.replay import LogReplay

    fuser = Fuser(spec, config)
    frames: Iterable[SensorFrame]
    if isinstance(replay, LogReplay):  # the lidar work that needs no accumulator runs in the replay process
        frames = replay.frames(prepare=fuser.prepare_frame)
    else:
        frames = replay.frames() if hasattr(replay, "frames") else replay
    pending = sorted(int(t) for t in times_ns) if times_ns is not None else []
    for frame in frames:
        while pending and frame.stamp_ns > pending[0] and fuser.n_frames:
            pending.pop(0)
            yield fuser.snapshot()
        if times_ns is not None and not pending:
            return
        fuser.update(frame)
        if every_n is not None and fuser.n_frames % every_n == 0:
            yield fuser.snapshot()
    if fuser.n_frames:
        for _ in pending:
            yield fuser.snapshot()
