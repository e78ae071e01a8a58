"""Frames replayed from a drive log: the contract between logs/, grid/ and sim/.

All stamps are integer nanoseconds of log time. Arrays are numpy; no ROS types leak past logs/.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from mapcheck.geo import SE3
from mapcheck.typing import Float32Array, FloatArray, Int32Array, IntArray, UInt8Array

if TYPE_CHECKING:
    from mapcheck.logs.images import CameraImage


@dataclass(frozen=True)
class LidarSweep:
    """One lidar sweep in its sensor frame.

    ``points_sensor`` (N, 3) float32 metres, ``intensity`` (N,) float32 in the sensor's own scale,
    ``ring`` (N,) integer (int32 when decoded) beam index or None; NaN/inf points are already removed.
    """

    stamp_ns: int
    frame_id: str
    points_sensor: Float32Array
    intensity: Float32Array
    ring: Int32Array | IntArray | None = None
    intensity_scale: float = 1.0  # the sensor's nominal max intensity (e.g. 255, 1.0, 4096)

    def __post_init__(self) -> None:
        if self.points_sensor.ndim != 2 or self.points_sensor.shape[1] != 3:
            raise ValueError(f"points_sensor must be (N, 3), got {self.points_sensor.shape}")
        if self.intensity.shape != (self.points_sensor.shape[0],):
            raise ValueError("intensity must be (N,) matching points_sensor")

    @property
    def n_points(self) -> int:
        """Number of points."""
        return int(self.points_sensor.shape[0])


@dataclass(frozen=True)
class PoseSample:
    """Pose of base_link in the map frame at ``stamp_ns`` (``map_T_base``)."""

    stamp_ns: int
    map_T_base: SE3
    source: str = "odometry"  # odometry | pose | tf | gnss
    velocity_mps: FloatArray | None = None  # (3,) in the map frame where known


@dataclass(frozen=True)
class GnssFix:
    """A NavSatFix: WGS84 degrees, metres; ``status`` < 0 means no fix."""

    stamp_ns: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    status: int = 0
    horizontal_std_m: float = float("nan")


@dataclass(frozen=True)
class TrackedObjects:
    """Tracked objects at one stamp, in ``frame_id`` (usually map).

    Arrays of length N: ``track_id`` int64, ``label`` uint8 (see ``LABELS``), ``xy_m`` (N, 2),
    ``yaw_rad`` (N,), ``velocity_mps`` (N, 2), ``size_m`` (N, 2) length and width. ``derived`` is True when the
    tracks were made by mapcheck from lidar rather than read from the log.
    """

    stamp_ns: int
    frame_id: str
    track_id: IntArray
    label: UInt8Array
    xy_m: FloatArray
    yaw_rad: FloatArray
    velocity_mps: FloatArray
    size_m: FloatArray
    derived: bool = False

    LABELS: tuple[str, ...] = field(default=("unknown", "car", "truck", "bus", "bicycle", "pedestrian"), repr=False)

    @property
    def n(self) -> int:
        """Number of objects."""
        return int(self.track_id.shape[0])


@dataclass(frozen=True)
class GroundLayer:
    """A camera-derived bird's-eye-view layer (one nav_msgs/OccupancyGrid).

    ``values`` (H, W) float32: for ``markings`` paint likelihood 0..1 (NaN = not seen); for ``semantics`` a
    class id (0 unknown, 1 road, 2 sidewalk, 3 grass, 4 other; NaN = not seen). Cell (r, c) has its centre at
    ``frame_T_grid.apply([(c + 0.5) * res, (r + 0.5) * res, 0])`` in ``frame_id``. ``weight`` (H, W) 0..1 is the
    confidence of each cell (None: 1 everywhere, as for the layers read from a log).
    """

    stamp_ns: int
    frame_id: str
    name: str  # markings | semantics
    resolution_m: float
    frame_T_grid: SE3
    values: Float32Array
    weight: Float32Array | None = None


SEMANTIC_CLASSES: tuple[str, ...] = ("unknown", "road", "sidewalk", "grass", "other")


@dataclass(frozen=True)
class SensorFrame:
    """Everything fusion needs at one lidar sweep, already time-aligned by the replay.

    ``map_T_base`` is the ego pose interpolated to the sweep stamp; ``base_T_sensor`` the lidar extrinsic;
    ``tracks`` the latest tracked objects at or before the stamp (None when the log has none);
    ``ground`` the latest camera-derived layers by name (empty when the log has none); ``images`` the newest
    camera image of each camera stamped since the previous frame and at or before this one (each image rides
    with one frame only).
    """

    stamp_ns: int
    sweep: LidarSweep
    map_T_base: SE3
    base_T_sensor: SE3
    tracks: TrackedObjects | None = None
    ground: dict[str, GroundLayer] = field(default_factory=dict)
    pose_source: str = "odometry"
    extrinsic_source: str = "tf"  # tf (from /tf_static or /tf) | config | identity (none found: a default)
    # Work a consumer already did on this frame in the replay process, by consumer (e.g. fusion's "lidar"
    # SweepPrep); empty from the in-process replay, where the consumer does it itself.
    prepared: dict[str, Any] = field(default_factory=dict)
    images: dict[str, CameraImage] = field(default_factory=dict)
