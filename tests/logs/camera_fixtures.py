"""Flat simulated worlds seen by the simulator's camera, and small logs with camera images written by LogWriter."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from mapcheck.geo import SE2, SE3
from mapcheck.logs.types import LidarSweep, PoseSample
from mapcheck.logs.writer import LogWriter
from mapcheck.sim.camera_images import CameraRig, CameraRigConfig, ImageCameraConfig
from mapcheck.sim.scene import Material, Scene
from tests.grid.synthetic import BASE_T_SENSOR, Box, ray_cast

NS = 1_000_000_000
T0_NS = 1_700_000_000 * NS
DT_NS = 100_000_000
SPEED_MPS = 5.0
STOP_X_M = 14.0  # the painted stop line's centre (map x), 0.4 m wide, across the road (y -6..6)
SMALL = ImageCameraConfig(width_px=480, height_px=270)  # fast tests: the geometry scales with the image


def flat_scene(stop_x_m: float = STOP_X_M, width_m: float = 0.4) -> Scene:
    """Asphalt from x = -20 to 80 m, y = -20..20 m, with one painted stop line and a dashed lane line."""
    res = 0.05
    h, w = int(40 / res), int(100 / res)
    material = np.full((h, w), int(Material.ASPHALT), np.uint8)
    paint = np.zeros((h, w), np.uint8)
    x0, y0 = -20.0, -20.0
    c0, c1 = int((stop_x_m - width_m / 2 - x0) / res), int((stop_x_m + width_m / 2 - x0) / res)
    r0, r1 = int((-6.0 - y0) / res), int((6.0 - y0) / res)
    paint[r0:r1, c0:c1] = 255
    for xs in np.arange(2.0, 60.0, 9.0):  # dashes 3 m on 6 m off, 0.15 m wide, at y = -1.75
        paint[int((-1.825 - y0) / res):int((-1.675 - y0) / res), int((xs - x0) / res):int((xs + 3 - x0) / res)] = 255
    return Scene(np.array([x0, y0]), res, material, paint, np.zeros((h, w), np.float16), np.zeros((0, 8)),
                 np.zeros((0, 5)))


def pose_at(stamp_ns: int) -> PoseSample:
    """The ego drives along +x at 5 m/s from x = 0 at T0."""
    t = (stamp_ns - T0_NS) / NS
    return PoseSample(stamp_ns, SE3.from_se2(SE2(SPEED_MPS * t, 0.0, 0.0)), velocity_mps=np.array([SPEED_MPS, 0, 0]))


def render(scene: Scene, map_T_base: SE3, camera: ImageCameraConfig = SMALL, seed: int = 0) -> np.ndarray:
    """One BGR image of the simulator's camera."""
    rig = CameraRig(CameraRigConfig((camera,)), seed)
    return rig.render(scene, map_T_base, np.zeros((0, 8)), 0.0)[0]


def sweep(stamp_ns: int, boxes: list[Box] | None = None) -> LidarSweep:
    """A 16-beam ray-cast sweep of the flat world (plus ``boxes``) at the ego pose."""
    map_T_sensor = pose_at(stamp_ns).map_T_base.compose(BASE_T_SENSOR)
    pts, inten = ray_cast(map_T_sensor, boxes or [], [], n_beams=16, n_azimuth=512)
    return LidarSweep(stamp_ns, "lidar", pts.astype(np.float32), inten.astype(np.float32), intensity_scale=255.0)


def write_camera_log(path: Path, fmt: str = "mcap", n: int = 6, image: str = "jpeg", camera_info: bool = True,
                     broken: tuple[int, ...] = (), camera: ImageCameraConfig = SMALL) -> Path:
    """Lidar + odometry + /tf_static + camera0 images (``jpeg``, ``png``, ``rgb8``, ``bgr8``, ``mono8``).

    ``broken``: indices of images written as truncated JPEG bytes.
    """
    scene = flat_scene()
    model = camera.model
    with LogWriter(path, fmt) as w:
        w.write_static_tf(T0_NS, "base_link", "lidar", BASE_T_SENSOR)
        w.write_static_tf(T0_NS, "base_link", camera.frame_id, camera.base_T_optical)
        for k in range(n):
            t = T0_NS + k * DT_NS
            pose = pose_at(t)
            w.write_pose(pose)
            w.write_lidar(sweep(t))
            if camera_info:
                w.write_camera_info(camera.name, t, camera.frame_id, model)
            bgr = render(scene, pose.map_T_base, camera, seed=k)
            if image in ("jpeg", "png"):
                ok, buf = cv2.imencode(".jpg" if image == "jpeg" else ".png", bgr)
                data = buf.tobytes()
                if k in broken:
                    data = data[: len(data) // 3]
                w.write_compressed_image(camera.name, t, camera.frame_id, data, image)
            else:
                pixels = {"rgb8": bgr[..., ::-1], "bgr8": bgr, "mono8": cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)}[image]
                w.write_image(camera.name, t, camera.frame_id, np.ascontiguousarray(pixels), image)
    return path
