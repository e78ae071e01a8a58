"""The lidar's ground and obstacles in the vehicle frame, for projecting camera images (grid/camera_images.py).

``SweepGround.from_frame`` takes one sweep (at most ``MAX_POINTS``, evenly strided) in base_link: the ground is
the minimum z per 2 m tile, holes filled from neighbours (3 rings, then the base_link plane z = 0), clipped from
above by the neighbours' minimum + 0.3 m and from below by their median - 0.3 m, then box-blurred (as the lidar
layers' ground, docs/grid.md); obstacles are the points 0.3..3 m above it. Both depend on the sweep alone, so the
camera path stays stateless.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from mapcheck.geo import SE3
from mapcheck.logs.types import SensorFrame
from mapcheck.typing import Float32Array, FloatArray

TILE_M = 2.0
EXTENT_M = (-32.0, 64.0, -48.0, 48.0)  # x_min, x_max, y_min, y_max of the tiles (base_link)
MAX_STEP_M = 0.3
OBSTACLE_M = (0.3, 3.0)
MAX_POINTS = 12_000


@dataclass(frozen=True)
class SweepGround:
    """Ground height (base_link z, m) on a tile lattice around base_link, and the obstacle points' xy."""

    tiles: Float32Array  # (rows, cols): tile (i, j) centred at x0 + (j + 0.5) TILE_M, y0 + (i + 0.5) TILE_M
    observed: float  # fraction of tiles with a ground return of their own
    obstacles_xy: FloatArray  # (N, 2) base_link xy of obstacle returns
    base_stamp_ns: int
    map_T_base: SE3  # the sweep's pose: what base_link means for ``tiles``

    @classmethod
    def from_frame(cls, frame: SensorFrame) -> SweepGround | None:
        """From a frame's sweep (None when it has no point in the tile area)."""
        pts = np.asarray(frame.sweep.points_sensor, dtype=np.float32)
        if pts.shape[0] == 0:
            return None
        pts = pts[:: max(1, pts.shape[0] // MAX_POINTS)]  # 2 m tiles need no more: a 128-beam sweep costs the same
        r, t = frame.base_T_sensor.rotation.astype(np.float32), frame.base_T_sensor.translation.astype(np.float32)
        x, y, z0 = pts[:, 0], pts[:, 1], pts[:, 2]  # written out: a BLAS matmul stalls on a busy machine
        p = np.stack([r[k, 0] * x + r[k, 1] * y + r[k, 2] * z0 + t[k] for k in range(3)], axis=1)
        x0, x1, y0, y1 = EXTENT_M
        nc, nr = int(round((x1 - x0) / TILE_M)), int(round((y1 - y0) / TILE_M))
        j = np.floor((p[:, 0] - x0) / TILE_M).astype(np.int64)
        i = np.floor((p[:, 1] - y0) / TILE_M).astype(np.int64)
        ok = (i >= 0) & (i < nr) & (j >= 0) & (j < nc) & (p[:, 2] > -5.0) & (p[:, 2] < 5.0)
        ok &= np.hypot(p[:, 0], p[:, 1]) > 1.5  # not the ego's own body
        if not ok.any():
            return None
        flat = i[ok] * nc + j[ok]
        z = p[ok, 2].astype(np.float32)
        tmin = np.full(nr * nc, np.inf, np.float32)
        order = np.argsort(flat, kind="stable")  # minimum per tile by sorting: np.minimum.at is 5x slower
        fs = flat[order]
        starts = np.flatnonzero(np.r_[True, fs[1:] != fs[:-1]])
        tmin[fs[starts]] = np.minimum.reduceat(z[order], starts)
        gt = tmin.reshape(nr, nc)
        observed = float(np.isfinite(gt).mean())
        kernel = np.ones((3, 3), np.uint8)
        for _ in range(3):
            holes = ~np.isfinite(gt)
            if not holes.any():
                break
            gt = np.where(holes, cv2.erode(gt, kernel, borderType=cv2.BORDER_REPLICATE), gt)
        gt = np.where(np.isfinite(gt), gt, np.float32(0.0)).astype(np.float32)
        step = np.float32(MAX_STEP_M)
        for _ in range(2):
            gt = np.minimum(gt, cv2.erode(gt, kernel, borderType=cv2.BORDER_REPLICATE) + step)
            gt = np.maximum(gt, cv2.medianBlur(gt, 3) - step)
        gt = np.ascontiguousarray(cv2.blur(gt, (3, 3), borderType=cv2.BORDER_REPLICATE), dtype=np.float32)
        h = z - gt.ravel()[flat]
        obst = (h > OBSTACLE_M[0]) & (h < OBSTACLE_M[1])
        return cls(gt, observed, p[ok][obst, :2].astype(np.float64), frame.stamp_ns, frame.map_T_base)

    def height_at(self, x_m: Float32Array, y_m: Float32Array) -> Float32Array:
        """Ground z (base_link of the sweep) at base_link points, bilinear between tile centres."""
        x0, _, y0, _ = EXTENT_M
        mx = np.asarray((x_m - np.float32(x0)) / np.float32(TILE_M) - np.float32(0.5), dtype=np.float32)
        my = np.asarray((y_m - np.float32(y0)) / np.float32(TILE_M) - np.float32(0.5), dtype=np.float32)
        out = cv2.remap(self.tiles, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return np.asarray(out, dtype=np.float32)
