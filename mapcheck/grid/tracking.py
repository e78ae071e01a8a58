"""Tracks derived from lidar when a log has no perception output (flagged ``TrackedObjects.derived=True``).

Per sweep, the obstacle cells (points ``obstacle_min_m`` .. ``obstacle_max_m`` above the local ground, from
:mod:`mapcheck.grid.lidar`) are binned into ``cluster_factor`` x coarser cells and split into 8-connected
clusters; clusters of plausible object size (at most ``max_extent_m`` across, at least ``min_cells`` cells) become
detections at their centroid. Detections are associated to tracks (Hungarian assignment on the distance to each
track's predicted position, gated at ``gate_m``) and filtered by a constant-velocity Kalman filter (state x, y,
vx, vy in the map frame). Tracks missed for ``max_misses`` sweeps are dropped. Only confirmed tracks (``min_hits``
updates) that move are output: filtered speed > ``min_speed_mps``, at least ``min_travel_m`` from where the track
started, a mean speed since then (net travel / age) > ``min_speed_mps`` and a straight path (net travel / length of
the path of its detections >= ``min_straightness``), so the centroid jitter of parked cars, walls and vegetation
seen from a moving viewpoint does not leave traffic history.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from mapcheck.grid.spec import WorldGrid
from mapcheck.logs.types import TrackedObjects
from mapcheck.typing import AnyArray, FloatArray


@dataclass(frozen=True)
class TrackerParams:
    """Constants of the lidar tracker."""

    cluster_factor: int = 2
    min_cells: int = 4
    max_extent_m: float = 8.0
    gate_m: float = 2.5
    accel_std_mps2: float = 3.0
    meas_std_m: float = 0.3
    init_vel_std_mps: float = 10.0
    max_misses: int = 3
    min_hits: int = 5
    min_speed_mps: float = 1.0
    min_travel_m: float = 2.0
    min_straightness: float = 0.8


@dataclass(frozen=True)
class Detections:
    """Clusters of one sweep: ``xy_m`` (M, 2) map-frame centroids, ``size_m`` (M, 2) map-aligned extents."""

    xy_m: FloatArray
    size_m: FloatArray


def cluster_obstacles(obstacle_cells: AnyArray, grid: WorldGrid, params: TrackerParams) -> Detections:
    """Connected clusters of obstacle cells (flat indices into ``grid``) as map-frame detections."""
    f = params.cluster_factor
    n = grid.size
    if obstacle_cells.shape[0] == 0:
        return Detections(np.zeros((0, 2)), np.zeros((0, 2)))
    rows, cols = obstacle_cells // (n * f), (obstacle_cells % n) // f
    r0, c0 = int(rows.min()), int(cols.min())
    img = np.zeros((int(rows.max()) - r0 + 1, int(cols.max()) - c0 + 1), np.uint8)  # the cells' bounding box
    img[rows - r0, cols - c0] = 1
    count, _, stats, centroids = cv2.connectedComponentsWithStats(img, connectivity=8)
    if count <= 1:
        return Detections(np.zeros((0, 2)), np.zeros((0, 2)))
    stats, centroids = stats[1:], centroids[1:] + [c0, r0]
    cell_m = f * grid.resolution_m
    ext = stats[:, [cv2.CC_STAT_WIDTH, cv2.CC_STAT_HEIGHT]].astype(np.float64) * cell_m
    ok = (stats[:, cv2.CC_STAT_AREA] >= params.min_cells) & (ext.max(axis=1) <= params.max_extent_m)
    # Coarse pixel centroid (x = col, y = row, centres at integers) -> fine continuous (row, col).
    rc = np.column_stack([(centroids[ok, 1] + 0.5) * f, (centroids[ok, 0] + 0.5) * f])
    return Detections(grid.cell_to_map(rc), ext[ok])


class LidarTracker:
    """Constant-velocity multi-object tracker over lidar clusters; ``update`` returns moving confirmed tracks."""

    def __init__(self, params: TrackerParams | None = None) -> None:
        self.p = params or TrackerParams()
        self.x = np.zeros((0, 4))  # x, y, vx, vy
        self.P = np.zeros((0, 4, 4))
        self.ids = np.zeros(0, np.int64)
        self.hits = np.zeros(0, np.int64)
        self.misses = np.zeros(0, np.int64)
        self.start = np.zeros((0, 2))
        self.size = np.zeros((0, 2))
        self.born_ns = np.zeros(0, np.int64)
        self.last_z = np.zeros((0, 2))
        self.path_m = np.zeros(0)
        self._next_id = 1
        self._stamp_ns: int | None = None

    def _predict(self, dt: float) -> None:
        F = np.eye(4)
        F[0, 2] = F[1, 3] = dt
        q = self.p.accel_std_mps2**2
        G = np.array([[0.5 * dt * dt, 0], [0, 0.5 * dt * dt], [dt, 0], [0, dt]])
        Q = q * G @ G.T
        self.x = self.x @ F.T
        self.P = F @ self.P @ F.T + Q

    def update(self, stamp_ns: int, det: Detections) -> TrackedObjects:
        """Advance to ``stamp_ns`` with this sweep's detections; returns the moving confirmed tracks."""
        p = self.p
        dt = 0.1 if self._stamp_ns is None else max(0.0, (stamp_ns - self._stamp_ns) * 1e-9)
        self._stamp_ns = stamp_ns
        self._predict(min(dt, 1.0))
        n_t, n_d = self.x.shape[0], det.xy_m.shape[0]
        matched_t = np.zeros(n_t, bool)
        matched_d = np.zeros(n_d, bool)
        if n_t and n_d:
            from scipy.optimize import linear_sum_assignment  # lazy: scipy.optimize takes ~0.8 s to import

            dist = np.linalg.norm(self.x[:, None, :2] - det.xy_m[None, :, :], axis=2)
            cost = np.where(dist <= p.gate_m, dist, 1e6)
            ti, di = linear_sum_assignment(cost)
            good = cost[ti, di] < 1e6
            ti, di = ti[good], di[good]
            self._correct(ti, det.xy_m[di])
            self.path_m[ti] += np.linalg.norm(det.xy_m[di] - self.last_z[ti], axis=1)
            self.last_z[ti] = det.xy_m[di]
            self.size[ti] = det.size_m[di]
            matched_t[ti], matched_d[di] = True, True
        self.hits[matched_t] += 1
        self.misses[matched_t] = 0
        self.misses[~matched_t] += 1
        keep = self.misses <= p.max_misses
        self._select(keep)
        new = np.flatnonzero(~matched_d)
        if new.shape[0]:
            k = new.shape[0]
            x0 = np.column_stack([det.xy_m[new], np.zeros((k, 2))])
            P0 = np.zeros((k, 4, 4))
            P0[:, 0, 0] = P0[:, 1, 1] = p.meas_std_m**2
            P0[:, 2, 2] = P0[:, 3, 3] = p.init_vel_std_mps**2
            self.x = np.vstack([self.x, x0])
            self.P = np.concatenate([self.P, P0])
            self.ids = np.concatenate([self.ids, np.arange(self._next_id, self._next_id + k)])
            self._next_id += k
            self.hits = np.concatenate([self.hits, np.ones(k, np.int64)])
            self.misses = np.concatenate([self.misses, np.zeros(k, np.int64)])
            self.start = np.vstack([self.start, det.xy_m[new]])
            self.size = np.vstack([self.size, det.size_m[new]])
            self.born_ns = np.concatenate([self.born_ns, np.full(k, stamp_ns, np.int64)])
            self.last_z = np.vstack([self.last_z, det.xy_m[new]])
            self.path_m = np.concatenate([self.path_m, np.zeros(k)])
        return self.moving(stamp_ns)

    def _correct(self, ti: AnyArray, z: FloatArray) -> None:
        P = self.P[ti]
        S = P[:, :2, :2] + np.eye(2) * self.p.meas_std_m**2
        K = P[:, :, :2] @ np.linalg.inv(S)
        innov = z - self.x[ti, :2]
        self.x[ti] = self.x[ti] + np.einsum("nij,nj->ni", K, innov)
        H = np.zeros((2, 4))
        H[0, 0] = H[1, 1] = 1.0
        self.P[ti] = (np.eye(4) - K @ H) @ P

    def _select(self, keep: AnyArray) -> None:
        self.x, self.P, self.ids = self.x[keep], self.P[keep], self.ids[keep]
        self.hits, self.misses = self.hits[keep], self.misses[keep]
        self.start, self.size, self.born_ns = self.start[keep], self.size[keep], self.born_ns[keep]
        self.last_z, self.path_m = self.last_z[keep], self.path_m[keep]

    def moving(self, stamp_ns: int) -> TrackedObjects:
        """The confirmed, currently observed, moving tracks as TrackedObjects in the map frame (derived=True)."""
        p = self.p
        speed = np.hypot(self.x[:, 2], self.x[:, 3])
        travel = np.linalg.norm(self.x[:, :2] - self.start, axis=1)
        age_s = np.maximum((stamp_ns - self.born_ns) * 1e-9, 1e-3)
        sel = (self.hits >= p.min_hits) & (self.misses == 0) & (speed > p.min_speed_mps) & (travel >= p.min_travel_m)
        net = np.linalg.norm(self.last_z - self.start, axis=1)
        sel &= (travel / age_s > p.min_speed_mps) & (net >= p.min_straightness * np.maximum(self.path_m, 1e-6))
        v = self.x[sel, 2:]
        ext = self.size[sel]
        yaw = np.arctan2(v[:, 1], v[:, 0])
        # Map-aligned extents -> length along the motion, width across (bounded by the box's extents).
        size = np.column_stack([ext.max(axis=1), ext.min(axis=1)]) if ext.shape[0] else np.zeros((0, 2))
        return TrackedObjects(
            stamp_ns=stamp_ns,
            frame_id="map",
            track_id=self.ids[sel].copy(),
            label=np.zeros(int(sel.sum()), np.uint8),
            xy_m=self.x[sel, :2].copy(),
            yaw_rad=yaw,
            velocity_mps=v.copy(),
            size_m=size,
            derived=True,
        )
