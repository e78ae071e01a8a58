"""The camera's BEV layers: pixel footprint vs range, fading, occlusion, semantics, grid placement."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mapcheck.geo import SE2, SE3
from mapcheck.sim.camera import Camera, CameraConfig
from mapcheck.sim.lidar import Obstacles
from mapcheck.sim.scene import Material, Scene

RES = 0.1
LINES_AT = (6.0, 12.0, 20.0, 30.0, 40.0)  # depth from the camera (m) of 0.5 m wide painted bands


def scene(boxes: np.ndarray | None = None) -> Scene:
    n = 1200
    origin = np.array([-60.0, -60.0])
    material = np.full((n, n), Material.ASPHALT, np.uint8)
    paint = np.zeros((n, n), np.uint8)
    xs = origin[0] + (np.arange(n) + 0.5) * RES
    ys = origin[1] + (np.arange(n) + 0.5) * RES
    material[:, xs < -1.0] = Material.GRASS
    material[ys > 8.0, :] = Material.CONCRETE
    material[ys > 12.0, :] = Material.GRASS
    for d in LINES_AT:
        paint[:, (xs >= d) & (xs < d + 0.5)] = 255
    b = np.zeros((0, 8)) if boxes is None else boxes
    return Scene(origin, RES, material, paint, np.zeros((n, n), np.float32), b, np.zeros((0, 5)))


def observe(sc: Scene, dynamic: np.ndarray | None = None, seed: int = 0):  # noqa: ANN201
    cam = Camera(CameraConfig(marking_noise=0.0, semantic_error_far=0.0))
    base = SE3.from_se2(SE2(-cam.config.mount_xyz_m[0], 0.0, 0.0))  # camera ground point at the origin
    return cam, cam.observe(sc, Obstacles(sc.boxes, sc.cylinders), base, np.random.default_rng(seed), 5, dynamic)


def centre_row(layer) -> np.ndarray:  # noqa: ANN001
    return layer.values[layer.values.shape[0] // 2]


def test_stop_line_is_about_one_pixel_high_at_30_m() -> None:
    cfg = CameraConfig()
    assert cfg.line_height_px(0.5, 30.0) == pytest.approx(1.0, abs=0.25)
    assert cfg.line_height_px(0.5, 10.0) == pytest.approx(9 * cfg.line_height_px(0.5, 30.0), rel=1e-6)


def test_markings_blur_and_fade_with_range() -> None:
    cam, (mark, _) = observe(scene())
    row = centre_row(mark)
    cell = cam.config.cell_m
    peaks, widths = [], []
    for d in LINES_AT:
        seg = row[int((d - 3) / cell): int((d + 3.5) / cell)]
        peaks.append(float(np.nanmax(seg)))
        widths.append(int(np.sum(seg > 0.02)))
    assert peaks[0] > 0.9
    assert all(a > b for a, b in zip(peaks, peaks[1:], strict=False)), peaks
    assert widths[-1] > widths[0] + 2, widths  # the footprint smears a far line over more cells
    assert peaks[-1] < 0.3
    # plain asphalt between lines reads as no paint
    assert float(np.nanmax(row[int(8 / cell): int(10 / cell)])) < 0.05


def test_objects_hide_the_ground_behind_them() -> None:
    car = np.array([[15.0, 0.0, 0.0, 4.6, 1.9, 0.0, 1.5, Material.VEHICLE]])
    _, (free, _) = observe(scene())
    _, (hidden, sem) = observe(scene(), dynamic=car)
    row_free, row_hidden = centre_row(free), centre_row(hidden)
    cell = 0.2
    behind = slice(int(18 / cell), int(44 / cell))
    assert np.all(np.isfinite(row_free[behind]))
    assert np.all(np.isnan(row_hidden[behind]))  # 1.5 m car, 1.5 m camera: the shadow has no end
    assert np.all(np.isnan(centre_row(sem)[behind]))
    assert np.isfinite(row_hidden[int(10 / cell)])  # in front of the car: seen
    low = np.array([[15.0, 0.0, 0.0, 1.0, 1.9, 0.0, 0.5, Material.CONCRETE]])  # a 0.5 m block: finite shadow
    _, (part, _) = observe(scene(boxes=low))
    row = centre_row(part)
    end = 15.5 * 1.5 / (1.5 - 0.5)  # s_out * h / (h - z)
    assert np.all(np.isnan(row[int(16 / cell): int((end - 0.5) / cell)]))
    assert np.all(np.isfinite(row[int((end + 0.6) / cell): int(44 / cell)]))


def test_semantics_classes_and_field_of_view() -> None:
    cam, (mark, sem) = observe(scene())
    v = sem.values
    seen = np.isfinite(v)
    # the grid: columns along the camera's x (depth), rows along y, row 0 at y = -half width
    rows, cols = v.shape
    c = (np.arange(cols) + 0.5) * cam.config.cell_m
    r = (np.arange(rows) + 0.5) * cam.config.cell_m - 0.5 * rows * cam.config.cell_m
    X, Y = np.meshgrid(c, r)
    fov = (np.abs(Y) <= X * math.tan(math.radians(45.0))) & (X >= 2.0) & (X <= 45.0)
    assert not seen[~fov].any()
    assert seen[fov].mean() > 0.99
    assert np.all(v[seen & (Y < 7.5) & (X > 3)] == 1)  # road
    assert np.all(v[seen & (Y > 8.7) & (Y < 11.3) & (X > 3) & (X < 25)] == 2)  # sidewalk
    assert np.all(v[seen & (Y > 12.8) & (X > 3) & (X < 25)] == 3)  # grass
    assert np.array_equal(np.isfinite(mark.values), seen)


def test_layer_grid_frame_places_cells_in_the_map() -> None:
    cam = Camera(CameraConfig(marking_noise=0.0))
    sc = scene()
    yaw = 0.3
    base = SE3.from_se2(SE2(-5.0, 1.0, yaw))
    mark, sem = cam.observe(sc, Obstacles(sc.boxes, sc.cylinders), base, np.random.default_rng(0), 9)
    assert mark.frame_id == "map" and mark.stamp_ns == 9 and mark.name == "markings" and sem.name == "semantics"
    v = mark.values
    rr, cc = np.nonzero(np.nan_to_num(v) > 0.8)
    centres = mark.frame_T_grid.apply(np.column_stack([(cc + 0.5) * 0.2, (rr + 0.5) * 0.2, np.zeros(len(rr))]))
    # every bright cell lies on (or within a cell of) a painted band
    rows_s, cols_s, inside = sc.cell_of(centres[:, :2])
    assert inside.all()
    near = np.zeros(len(rr), bool)
    for dc in (-2, -1, 0, 1, 2):
        near |= sc.paint[rows_s, np.clip(cols_s + dc, 0, sc.paint.shape[1] - 1)] > 0
    assert near.mean() > 0.98 and len(rr) > 100


def test_deterministic_for_a_seed() -> None:
    sc = scene()
    cam = Camera()
    obs = Obstacles(sc.boxes, sc.cylinders)
    a = cam.observe(sc, obs, SE3.from_se2(SE2(0, 0, 0.1)), np.random.default_rng(4), 1)
    b = cam.observe(sc, obs, SE3.from_se2(SE2(0, 0, 0.1)), np.random.default_rng(4), 1)
    assert np.array_equal(a[0].values, b[0].values, equal_nan=True)
    assert np.array_equal(a[1].values, b[1].values, equal_nan=True)
