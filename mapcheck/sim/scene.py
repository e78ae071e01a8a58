"""The simulator's scene: what the sensor models see. The contract between sim/world.py and sim/sensors.

Everything is in the map frame, metres. The ground is a raster (``resolution_m`` per cell, cell (r, c) has its
south-west corner at ``origin_m + (c, r) * resolution_m``, i.e. rows grow with y); objects above ground are
oriented boxes and vertical cylinders. Dynamic agents are not part of the scene: the drive adds them per tick.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from mapcheck.typing import FloatArray, UInt8Array


class Material(IntEnum):
    """Surface and object materials; lidar reflectivity and camera semantics depend on them."""

    NONE = 0  # outside the world
    ASPHALT = 1
    CONCRETE = 2  # sidewalk, curb
    GRASS = 3
    SOIL = 4
    BUILDING = 5
    VEHICLE = 6
    VEGETATION = 7  # tree crowns
    METAL = 8  # poles, signs
    PEDESTRIAN = 9


# Nominal lidar reflectivity (0..1) per material; paint adds on top of the ground material by its visibility.
REFLECTIVITY: dict[Material, float] = {
    Material.NONE: 0.0,
    Material.ASPHALT: 0.08,
    Material.CONCRETE: 0.25,
    Material.GRASS: 0.18,
    Material.SOIL: 0.15,
    Material.BUILDING: 0.3,
    Material.VEHICLE: 0.35,
    Material.VEGETATION: 0.2,
    Material.METAL: 0.5,
    Material.PEDESTRIAN: 0.25,
}
PAINT_REFLECTIVITY = 0.85  # retro-reflective road paint at full visibility


@dataclass(frozen=True)
class Scene:
    """Static scene for the sensors.

    ``material`` (H, W) uint8 Material of the ground; ``paint`` (H, W) uint8 paint visibility 0..255 (0 = none);
    ``ground_z_m`` (H, W) float32 ground height (curbs, sidewalks raised); ``boxes`` (N, 8) float64 rows of
    (cx, cy, yaw_rad, length, width, z_min, z_max, material); ``cylinders`` (M, 5) rows of
    (cx, cy, radius, z_max, material), standing on the ground.
    """

    origin_m: FloatArray  # (2,) map x, y of the raster's south-west corner
    resolution_m: float
    material: UInt8Array
    paint: UInt8Array
    ground_z_m: np.ndarray
    boxes: FloatArray
    cylinders: FloatArray

    def __post_init__(self) -> None:
        if self.material.shape != self.paint.shape or self.material.shape != self.ground_z_m.shape:
            raise ValueError("scene rasters must share one shape")
        if self.boxes.ndim != 2 or self.boxes.shape[1] != 8:
            raise ValueError("boxes must be (N, 8)")
        if self.cylinders.ndim != 2 or self.cylinders.shape[1] != 5:
            raise ValueError("cylinders must be (M, 5)")

    def cell_of(self, xy_m: FloatArray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Integer (rows, cols, inside) of the raster cells under (N, 2) map points."""
        p = (np.asarray(xy_m, dtype=np.float64).reshape(-1, 2) - self.origin_m) / self.resolution_m
        cols = np.floor(p[:, 0]).astype(np.int64)
        rows = np.floor(p[:, 1]).astype(np.int64)
        h, w = self.material.shape
        inside = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
        return rows, cols, inside
