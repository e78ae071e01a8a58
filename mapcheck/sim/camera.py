"""A forward camera's ground perception, as bird's-eye-view layers (ground markings, ground semantics).

The camera is a pinhole at height ``h`` above the road. A pixel row looking at ground depth ``x`` covers about
``x^2 / (f h)`` metres of road along the viewing ray (``f`` the focal length in pixels), so a 0.5 m stop line
is about one pixel high at 30 m. Each BEV cell therefore averages the scene's paint over that footprint (the
blur grows with range squared), the marking likelihood fades with depth, and semantics get noisier. A cell is
seen only inside the field of view, within range and where no box or cylinder (static or dynamic) hides the
ground from the camera: the shadow of an object of height ``z`` starting at ``s_in`` and ending at ``s_out``
covers ground up to ``s_out * h / (h - z)`` (unbounded when ``z >= h``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from mapcheck.errors import ConfigError
from mapcheck.geo import SE3
from mapcheck.logs.types import GroundLayer
from mapcheck.sim.lidar import Obstacles, box_spans, cylinder_spans, ground_height
from mapcheck.sim.scene import Material, Scene
from mapcheck.typing import BoolArray, FloatArray, IntArray

# Ground material -> SEMANTIC_CLASSES id (0 unknown, 1 road, 2 sidewalk, 3 grass, 4 other).
_SEMANTIC_OF_MATERIAL = np.zeros(256, np.float32)
_SEMANTIC_OF_MATERIAL[int(Material.ASPHALT)] = 1
_SEMANTIC_OF_MATERIAL[int(Material.CONCRETE)] = 2
_SEMANTIC_OF_MATERIAL[int(Material.GRASS)] = 3
_SEMANTIC_OF_MATERIAL[int(Material.SOIL)] = 3
for _m in (Material.BUILDING, Material.VEHICLE, Material.VEGETATION, Material.METAL, Material.PEDESTRIAN):
    _SEMANTIC_OF_MATERIAL[int(_m)] = 4


@dataclass(frozen=True)
class CameraConfig:
    """Forward camera geometry and perception quality."""

    mount_xyz_m: tuple[float, float, float] = (1.8, 0.0, 1.5)  # base_link -> camera
    hfov_deg: float = 90.0
    image_width_px: int = 2048
    min_depth_m: float = 2.0
    max_depth_m: float = 45.0
    cell_m: float = 0.2
    fade_depth_m: float = 32.0  # depth at which marking contrast has halved
    along_samples: int = 5
    occlusion_columns: int = 1440  # azimuth bins of the occlusion test (0.25 deg)
    marking_noise: float = 0.03
    semantic_error_far: float = 0.15  # chance of a wrong class at max depth

    def __post_init__(self) -> None:
        if not 10.0 <= self.hfov_deg <= 170.0:
            raise ConfigError(f"camera hfov {self.hfov_deg} deg is outside 10..170")
        if not 0 < self.min_depth_m < self.max_depth_m:
            raise ConfigError("camera needs 0 < min_depth_m < max_depth_m")
        if self.mount_xyz_m[2] <= 0.2:
            raise ConfigError("camera must be mounted above 0.2 m")

    @property
    def focal_px(self) -> float:
        """Focal length in pixels."""
        return 0.5 * self.image_width_px / math.tan(math.radians(0.5 * self.hfov_deg))

    @property
    def height_m(self) -> float:
        """Camera height above the ground at base_link."""
        return float(self.mount_xyz_m[2])

    @property
    def base_T_sensor(self) -> SE3:
        """base_link -> camera (x forward, y left, z up), published in /tf_static."""
        return SE3(np.eye(3), np.array(self.mount_xyz_m, dtype=np.float64))

    def footprint_along_m(self, depth_m: FloatArray) -> FloatArray:
        """Ground length one pixel row covers at a depth: ``x^2 / (f h)``."""
        d = np.asarray(depth_m, dtype=np.float64)
        return d * d / (self.focal_px * self.height_m)

    def line_height_px(self, line_width_m: float, depth_m: float) -> float:
        """Image height in pixels of a painted band ``line_width_m`` wide at ``depth_m``."""
        return float(line_width_m / self.footprint_along_m(np.array(depth_m)))


class Camera:
    """Produces the markings and semantics GroundLayers of one camera frame."""

    def __init__(self, config: CameraConfig | None = None) -> None:
        self.config = config or CameraConfig()

    @cached_property
    def _grid(self) -> tuple[int, int, IntArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        """The BEV grid's shape and its cells inside the field of view.

        Per seen cell: (x forward, y left) relative to the camera's ground point, and ``along_samples`` sample
        points spread over the pixel footprint along the viewing ray.
        """
        cfg = self.config
        half = math.radians(0.5 * cfg.hfov_deg)
        cols = int(math.ceil(cfg.max_depth_m / cfg.cell_m))
        rows = int(math.ceil(2 * cfg.max_depth_m * math.tan(half) / cfg.cell_m))
        c, r = np.meshgrid(np.arange(cols), np.arange(rows))
        gx: FloatArray = ((c + 0.5) * cfg.cell_m).ravel().astype(np.float64)
        gy: FloatArray = ((r + 0.5) * cfg.cell_m - 0.5 * rows * cfg.cell_m).ravel().astype(np.float64)
        visible = (gx >= cfg.min_depth_m) & (gx <= cfg.max_depth_m) & (np.abs(gy) <= gx * math.tan(half))
        vis: IntArray = np.flatnonzero(visible).astype(np.int64)
        x, y = gx[vis], gy[vis]
        rng_m = np.hypot(x, y)
        along = np.maximum(cfg.footprint_along_m(x) * rng_m / x, cfg.cell_m)
        k = (np.arange(cfg.along_samples) + 0.5) / cfg.along_samples - 0.5
        off = along[:, None] * k[None, :]
        sx: FloatArray = x[:, None] + off * (x / rng_m)[:, None]
        sy: FloatArray = y[:, None] + off * (y / rng_m)[:, None]
        return rows, cols, vis, x, y, sx, sy

    def observe(self, scene: Scene, static: Obstacles, map_T_base: SE3, rng: np.random.Generator, stamp_ns: int,
                dynamic_boxes: FloatArray | None = None) -> tuple[GroundLayer, GroundLayer]:
        """The (markings, semantics) layers seen from ``map_T_base`` at ``stamp_ns``, gridded in the map frame."""
        cfg = self.config
        rows, cols, vis, x, y, sx, sy = self._grid
        h = cfg.height_m
        yaw = map_T_base.yaw_rad
        cyaw, syaw = math.cos(yaw), math.sin(yaw)
        cam = map_T_base.apply(np.array([[cfg.mount_xyz_m[0], cfg.mount_xyz_m[1], 0.0]]))[0]
        origin = np.array([cam[0], cam[1], cam[2] + h])
        keep = ~self._occluded(scene, static, origin, dynamic_boxes, x, y, yaw)
        vis, x, sx, sy = vis[keep], x[keep], sx[keep], sy[keep]
        # every sample point of every seen cell -> scene raster cell
        res = scene.resolution_m
        cc = np.floor((cam[0] - scene.origin_m[0] + cyaw * sx - syaw * sy) / res).astype(np.int64)
        rr = np.floor((cam[1] - scene.origin_m[1] + syaw * sx + cyaw * sy) / res).astype(np.int64)
        hgt, wid = scene.paint.shape
        inside = (rr >= 0) & (rr < hgt) & (cc >= 0) & (cc < wid)
        flat = np.where(inside, rr * wid + cc, 0)
        paint = np.where(inside, scene.paint.ravel()[flat], 0).astype(np.float32) / 255.0
        # markings: paint averaged over the pixel footprint, fading with depth, plus detector noise
        fade = 1.0 / (1.0 + (x / cfg.fade_depth_m) ** 3)
        marking = paint.mean(axis=1) * fade
        marking += rng.normal(0.0, 1.0, len(x)) * (cfg.marking_noise * (1.0 + x / cfg.max_depth_m))
        # semantics: the material at one random point of the footprint, with depth-dependent errors
        pick = rng.integers(0, cfg.along_samples, len(x))
        sel = np.arange(len(x))
        mat = np.where(inside[sel, pick], scene.material.ravel()[flat[sel, pick]], 0)
        sem = _SEMANTIC_OF_MATERIAL[mat]
        wrong = rng.random(len(x)) < cfg.semantic_error_far * (x / cfg.max_depth_m) ** 2
        sem = np.where(wrong & (sem > 0), rng.integers(1, 4, len(x)).astype(np.float32), sem)
        seen = sem > 0
        mark_grid = np.full(rows * cols, np.nan, np.float32)
        sem_grid = np.full(rows * cols, np.nan, np.float32)
        mark_grid[vis[seen]] = np.clip(marking[seen], 0.0, 1.0)
        sem_grid[vis[seen]] = sem[seen]
        ground_z = float(ground_height(scene, cam[None, :2])[0][0])
        rot = np.array([[cyaw, -syaw, 0.0], [syaw, cyaw, 0.0], [0.0, 0.0, 1.0]])
        offset = np.array([cam[0], cam[1], ground_z]) + rot @ np.array([0.0, -0.5 * rows * cfg.cell_m, 0.0])
        map_T_grid = SE3(rot, offset)
        return (
            GroundLayer(int(stamp_ns), "map", "markings", cfg.cell_m, map_T_grid, mark_grid.reshape(rows, cols)),
            GroundLayer(int(stamp_ns), "map", "semantics", cfg.cell_m, map_T_grid, sem_grid.reshape(rows, cols)),
        )

    def _occluded(self, scene: Scene, static: Obstacles, origin: FloatArray, dynamic_boxes: FloatArray | None,
                  x: FloatArray, y: FloatArray, yaw: float) -> BoolArray:
        """Whether each ground cell (camera-relative x forward, y left) is hidden behind an object."""
        cfg = self.config
        h = cfg.height_m
        n_az = cfg.occlusion_columns
        reach = cfg.max_depth_m / math.cos(math.radians(0.5 * cfg.hfov_deg)) + 1.0
        n_bins = int(math.ceil(reach / cfg.cell_m)) + 2
        boxes = static.boxes[static.near_boxes(origin[:2], reach)]
        if dynamic_boxes is not None and len(dynamic_boxes):
            boxes = np.concatenate([boxes, np.asarray(dynamic_boxes, dtype=np.float64).reshape(-1, 8)])
        cyl = static.cylinders[static.near_cylinders(origin[:2], reach)]
        z_cam = origin[2]
        ground = z_cam - h
        sources = []
        if len(boxes):
            sources.append((box_spans(origin, boxes, n_az), boxes[:, 5] - ground, boxes[:, 6] - ground))
        if len(cyl):
            sources.append((cylinder_spans(origin, cyl, n_az), np.zeros(len(cyl)), cyl[:, 3] - ground))
        starts: list[FloatArray] = []
        ends: list[FloatArray] = []
        cols: list[IntArray] = []
        for spans, z_lo, z_hi in sources:
            top = z_hi[spans.obj]
            ok = (z_lo[spans.obj] < h) & (top > 0.05)
            end = np.where(top >= h - 1e-3, np.inf, spans.s_out * h / np.maximum(h - top, 1e-3))
            starts.append(spans.s_in[ok])
            ends.append(end[ok])
            cols.append(spans.col[ok])
        bearing = (np.arctan2(y, x) + yaw) % (2 * math.pi)
        cell_col = (np.floor(bearing / (2 * math.pi / n_az)).astype(np.int64)) % n_az
        cell_bin = np.minimum((np.hypot(x, y) / cfg.cell_m).astype(np.int64), n_bins - 1)
        if not starts:
            return np.zeros(len(x), bool)
        s0 = np.concatenate(starts)
        s1 = np.concatenate(ends)
        col = np.concatenate(cols)
        b0 = np.minimum((s0 / cfg.cell_m).astype(np.int64), n_bins - 1)
        b1 = np.minimum(np.where(np.isfinite(s1), s1 / cfg.cell_m, n_bins - 1), n_bins - 1).astype(np.int64) + 1
        diff = np.zeros((n_az, n_bins + 1), np.int32)
        np.add.at(diff, (col, b0), 1)
        np.add.at(diff, (col, b1), -1)
        polar = np.cumsum(diff, axis=1)[:, :n_bins] > 0
        return polar[cell_col, cell_bin]
