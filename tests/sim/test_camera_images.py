"""Simulated camera images: determinism, what a drive writes, and the sensors it leaves unchanged."""

from __future__ import annotations

from functools import cache
from pathlib import Path

import cv2
import numpy as np
import pytest

from mapcheck.errors import ConfigError
from mapcheck.geo import SE2, SE3
from mapcheck.hdmap.model import HDMap
from mapcheck.logs import open_log
from mapcheck.logs.issues import IssueLog
from mapcheck.logs.reader import merged_messages, open_sources
from mapcheck.sim.camera import CameraConfig
from mapcheck.sim.camera_images import CameraRig, CameraRigConfig, ImageCameraConfig
from mapcheck.sim.drive import DriveConfig, drive
from mapcheck.sim.lidar import LidarConfig
from mapcheck.sim.scene import Scene
from tests.logs.camera_fixtures import flat_scene
from tests.sim.test_drive_fixture import grid_town, town_scene

COARSE = {"lidar": LidarConfig(beams=32, azimuth_resolution_deg=2.0), "camera": CameraConfig(cell_m=1.0)}
SMALL = CameraRigConfig((ImageCameraConfig(width_px=320, height_px=180),), hz=5)


@cache
def town() -> tuple[HDMap, Scene]:
    m = grid_town(2, 2, spacing_m=70.0)
    return m, town_scene(m, buildings=True)


def test_images_are_deterministic_and_of_a_real_camera_size() -> None:
    scene, pose = flat_scene(), SE3.from_se2(SE2(2.0, 0.0, 0.0))
    rig = CameraRigConfig.preset("front")
    a = CameraRig(rig, 4).render(scene, pose, np.zeros((0, 8)), 8.0)[0]
    b = CameraRig(rig, 4).render(scene, pose, np.zeros((0, 8)), 8.0)[0]
    c = CameraRig(rig, 5).render(scene, pose, np.zeros((0, 8)), 8.0)[0]
    assert a.shape == (540, 960, 3) and np.array_equal(a, b) and not np.array_equal(a, c)
    ok, buf = cv2.imencode(".jpg", a, [cv2.IMWRITE_JPEG_QUALITY, 80])
    assert ok and len(buf) < 300_000
    # the stop line (x = 14 m, 12 m ahead of the camera) is brighter than the asphalt before it
    gray = cv2.cvtColor(a, cv2.COLOR_BGR2GRAY).astype(float)
    assert gray[400:540, 400:560].mean() < 120 and gray.max() > 200


def test_a_ring_has_six_autoware_named_cameras_with_optical_frames() -> None:
    rig = CameraRigConfig.preset("ring")
    assert [c.name for c in rig.cameras] == [f"camera{i}" for i in range(6)]
    cam = rig.cameras[1]
    R = cam.base_T_optical.rotation
    assert np.allclose(R[:, 2], [np.cos(np.radians(8)) * 0.5, np.cos(np.radians(8)) * np.sqrt(3) / 2,
                                 -np.sin(np.radians(8))], atol=1e-9)  # z forward, turned 60 deg left
    assert R[2, 1] < -0.9  # y down
    assert cam.frame_id == "camera_camera1/camera_optical_link"
    with pytest.raises(ConfigError):
        CameraRigConfig.preset("fisheye")


def _topics(path: Path) -> dict[str, list[bytes]]:
    out: dict[str, list[bytes]] = {}
    sources = open_sources([path], IssueLog())
    for _, topic, _, raw, _ in merged_messages(sources, None, IssueLog()):
        out.setdefault(topic, []).append(bytes(raw))
    for s in sources:
        s.close()
    return out


def test_a_drive_writes_images_and_leaves_the_other_sensors_unchanged(tmp_path: Path) -> None:
    m, sc = town()
    base = DriveConfig(duration_s=1.0, seed=3, n_vehicles=2, n_pedestrians=0, **COARSE)  # type: ignore[arg-type]
    plain = drive(m, sc, tmp_path / "plain.mcap", base)
    cams = drive(m, sc, tmp_path / "cams.mcap", DriveConfig(**{**base.__dict__, "camera_rig": SMALL,
                                                                "ground_layers": False}))
    img_topic = "/sensing/camera/camera0/image_rect_color/compressed"
    assert cams.messages[img_topic] == 6 and cams.messages["/sensing/camera/camera0/camera_info"] == 6
    assert "/perception/ground/markings" in plain.messages and "/perception/ground/markings" not in cams.messages
    a, b = _topics(tmp_path / "plain.mcap"), _topics(tmp_path / "cams.mcap")
    for topic in ("/sensing/lidar/points", "/localization/odometry", "/perception/tracked_objects"):
        assert a[topic] == b[topic], f"{topic} changed when cameras were added"
    with open_log(tmp_path / "cams.mcap") as replay:
        frames = list(replay.frames(prefetch=False))
        assert not replay.issues
    shots = [f.images["camera0"] for f in frames if f.images]
    assert len(shots) == 6 and shots[0].image.shape == (180, 320, 3)
    assert shots[0].model.distortion == "plumb_bob" and shots[0].model.d[:2] == (-0.05, 0.01)


def test_camera_rates_must_divide_the_lidar_rate() -> None:
    with pytest.raises(ConfigError, match="must divide the lidar rate"):
        DriveConfig(camera_images="front", camera_images_hz=3)
