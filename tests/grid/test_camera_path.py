"""The camera path: images projected onto the ground, the marking detector, weighted layers into the accumulator."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from mapcheck.geo import SE2, SE3
from mapcheck.grid.accumulator import WorldLayers
from mapcheck.grid.camera import CAMERA_LAYERS, integrate_ground_layer
from mapcheck.grid.camera_ground import SweepGround
from mapcheck.grid.camera_images import ImageParams, image_layers, marking_likelihood
from mapcheck.grid.fusion import Fuser, FusionParams
from mapcheck.grid.spec import GridSpec, WorldGrid
from mapcheck.logs.images import CameraImage
from mapcheck.logs.types import GroundLayer, SensorFrame
from tests.grid.synthetic import BASE_T_SENSOR, Box
from tests.logs.camera_fixtures import SMALL, STOP_X_M, T0_NS, flat_scene, pose_at, render, sweep


def _image(map_T_base: SE3, scene_stop_x: float = STOP_X_M, stamp_ns: int = T0_NS) -> CameraImage:
    bgr = render(flat_scene(scene_stop_x), map_T_base)
    ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 80])
    pixels = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    return CameraImage("camera0", "/t", stamp_ns, SMALL.frame_id, pixels, SMALL.model, SMALL.base_T_optical, map_T_base)


def _painted_cells(layer: GroundLayer, threshold: float = 0.5) -> np.ndarray:
    """Map xy of the layer's cells above ``threshold``."""
    r, c = np.nonzero(np.nan_to_num(layer.values) > threshold)
    local = np.column_stack([(c + 0.5) * layer.resolution_m, (r + 0.5) * layer.resolution_m, np.zeros(len(r))])
    return layer.frame_T_grid.apply(local)[:, :2]


@pytest.mark.parametrize("yaw_deg", [0.0, 30.0])
def test_a_painted_stop_line_projects_within_0_3_m_of_its_true_place_on_a_flat_world(yaw_deg: float) -> None:
    # the ego 8 m before the line, looking along +x; for the turned ego the world is turned with it
    yaw = math.radians(yaw_deg)
    world_T_scene = SE2(0.0, 0.0, yaw)
    ego = world_T_scene.compose(SE2(STOP_X_M - 8.0, 0.0, 0.0))
    # render in the scene frame, place the layer in the world frame: the scene is the world turned by yaw
    img = _image(SE3.from_se2(SE2(STOP_X_M - 8.0, 0.0, 0.0)))
    img = CameraImage(img.camera, img.topic, img.stamp_ns, img.frame_id, img.image, img.model, img.base_T_camera,
                      SE3.from_se2(ego))
    layers = image_layers(img, None)
    assert [g.name for g in layers] == ["markings", "semantics"]
    xy = world_T_scene.inverse().apply(_painted_cells(layers[0]))  # back into the scene frame
    lane = np.abs(xy[:, 1] + 1.75) < 0.6  # the dashed lane line
    assert np.any(lane & (xy[:, 0] > STOP_X_M + 2.0)), "the dashes beyond the stop line are seen"
    on_line = xy[(np.abs(xy[:, 1]) < 4.0) & ~lane]
    near_line = on_line[np.abs(on_line[:, 0] - STOP_X_M) < 1.5]
    assert len(near_line) >= 20, "the stop line is detected across the lane"
    assert abs(float(np.median(near_line[:, 0])) - STOP_X_M) < 0.3
    assert len(on_line) - len(near_line) < 0.1 * len(near_line) + 5, "asphalt off the paint stays unmarked"
    sem = layers[1].values
    assert np.mean(sem[np.isfinite(sem)] == 1.0) > 0.95, "a world of asphalt is road"


def test_the_lidar_ground_and_its_obstacles_shape_the_projection() -> None:
    stamp = T0_NS
    pose = pose_at(stamp)
    box = Box(pose.map_T_base.translation[0] + 9.0, -1.0, 0.0, 2.0, 2.0, 0.0, 1.5)
    frame = SensorFrame(stamp, sweep(stamp, [box]), pose.map_T_base, BASE_T_SENSOR)
    ground = SweepGround.from_frame(frame)
    assert ground is not None and abs(float(np.median(ground.tiles))) < 0.05  # flat world: z = 0 of base_link
    img = _image(pose.map_T_base)
    free = image_layers(img, None)[0]
    seen = image_layers(img, ground)[0]
    def seen_at(layer: GroundLayer, x: float, y: float) -> bool:
        local = layer.frame_T_grid.inverse().apply(np.array([[x, y, 0.0]]))[0]
        c, r = int(local[0] / layer.resolution_m), int(local[1] / layer.resolution_m)
        return bool(np.isfinite(layer.values[r, c]))
    behind = (pose.map_T_base.translation[0] + 14.0, -1.0 - 0.5 * (14 - 9) / 9)  # in the box's shadow
    assert seen_at(free, *behind) and not seen_at(seen, *behind)
    assert seen_at(seen, pose.map_T_base.translation[0] + 6.0, -1.0)  # in front of the box


def test_the_detector_keeps_narrow_bright_stripes_and_drops_wide_bright_areas() -> None:
    p = ImageParams()
    gray = np.full((200, 200), 80.0, np.float32)
    gray[50:53, 20:180] = 220.0  # 0.39 m stripe
    gray[100:190, 20:180] = 150.0  # a 11.7 m wide bright area (a sidewalk)
    valid = np.ones(gray.shape, bool)
    band = np.zeros(gray.shape, np.int32)
    lik = marking_likelihood(gray, valid, band, p)
    assert lik[51, 100] > 0.9
    assert lik[140, 100] < 0.05 and lik[20, 100] < 0.05
    half = valid.copy()
    half[:, 100:] = False  # unseen cells neither mark nor hide what is seen
    lik = marking_likelihood(gray, half, band, p)
    assert lik[51, 50] > 0.9 and lik[51, 150] == 0.0


def test_weighted_layers_average_by_their_confidence() -> None:
    world = WorldLayers(WorldGrid(0.26, 64), CAMERA_LAYERS, 12.0)
    world.reset(np.array([0.0, 0.0]))
    corner = world.grid.corner_m
    T = SE3.from_se2(SE2(float(corner[0]) + 2.6, float(corner[1]) + 2.6, 0.0))
    ones = np.ones((10, 10), np.float32)
    integrate_ground_layer(world, GroundLayer(1, "map", "markings", 0.26, T, ones, ones * 1.0), SE3())
    integrate_ground_layer(world, GroundLayer(2, "map", "markings", 0.26, T, ones * 0.0, ones * 0.25), SE3())
    v = world.layers["markings"][12:18, 12:18]
    assert np.allclose(v, 1.0 / 1.25, atol=1e-4)  # (1 * 1 + 0.25 * 0) / 1.25


def test_the_fuser_fills_the_markings_channel_from_images_only_where_no_ready_made_layer_is() -> None:
    frames = []
    for k in range(4):
        t = T0_NS + k * 100_000_000
        pose = pose_at(t)
        img = _image(pose.map_T_base, stamp_ns=t)
        frames.append(SensorFrame(t, sweep(t), pose.map_T_base, BASE_T_SENSOR, images={"camera0": img}))
    fuser = Fuser(GridSpec())
    for f in frames:
        fuser.update(fuser.prepare_frame(f) if f.stamp_ns % 200_000_000 else f)  # prepared or not: the same
    g = fuser.snapshot()
    assert g.valid["camera"] and fuser.channel_frames["markings"] == 4
    mark = g.channel("markings")
    ego_x = float(g.map_T_ego.translation[0])
    rc = GridSpec().ego_to_cell(np.array([[STOP_X_M - ego_x, 0.0]]))[0]
    r, c = int(rc[0]), int(rc[1])
    assert mark[r - 2:r + 3, c - 3:c + 4].max() > 0.5, "the stop line is in the markings channel"
    assert float(np.mean(mark > 0.5)) < 0.01
    never = Fuser(GridSpec(), params=FusionParams(camera_images="never"))
    for f in frames:
        never.update(f)
    assert not never.snapshot().valid["camera"]


def test_prepared_and_unprepared_image_frames_fuse_to_the_same_grid() -> None:
    frames = []
    for k in range(3):
        t = T0_NS + k * 100_000_000
        pose = pose_at(t)
        frames.append(SensorFrame(t, sweep(t), pose.map_T_base, BASE_T_SENSOR,
                                  images={"camera0": _image(pose.map_T_base, stamp_ns=t)}))
    a, b = Fuser(GridSpec()), Fuser(GridSpec())
    for f in frames:
        a.update(f)
        b.update(b.prepare_frame(f))
    assert np.array_equal(a.snapshot().grid, b.snapshot().grid)
