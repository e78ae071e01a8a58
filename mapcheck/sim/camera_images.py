"""Simulated camera images (JPEG CompressedImage + CameraInfo + /tf_static), rendered from the Scene.

Each camera is a pinhole with small plumb_bob distortion (k1, k2). Per pixel the ray is undone through the
distortion once (``CameraModel.rays``) and intersected with the flat ground under base_link; per frame those
ground points are moved to the map with the ego pose (one affine step), corrected once for the height field
(kerbs, raised sidewalks: the ray meets the plane at the sampled height), and the Scene's material, paint and a
world-fixed grain texture (it also wears the paint) are sampled with ``cv2.remap``. Boxes (buildings, parked cars,
poles, tree crowns and trunks, traffic) are painted far to near as flat-coloured convex silhouettes. On top:
sky and distance haze, a slowly drifting exposure, vignetting, sensor noise, a little vertical motion blur at
speed and the JPEG encoding itself (quality ``jpeg_quality``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from mapcheck.errors import ConfigError
from mapcheck.geo import SE3
from mapcheck.logs.images import CameraModel
from mapcheck.logs.writer import LogWriter
from mapcheck.sim.scene import Material, Scene
from mapcheck.typing import Float32Array, FloatArray, UInt8Array

RING_NAMES = tuple(f"camera{i}" for i in range(6))
_GROUND_BGR = np.zeros((256, 3), np.uint8)
_GROUND_BGR[:] = (60, 66, 70)  # outside the world: dark soil
for _m, _c in ((Material.ASPHALT, (80, 78, 76)), (Material.CONCRETE, (148, 152, 156)),
               (Material.GRASS, (62, 128, 84)), (Material.SOIL, (72, 102, 128))):
    _GROUND_BGR[int(_m)] = _c
_GROUND_LUT = _GROUND_BGR.reshape(1, 256, 3)
_BOX_BGR = {int(Material.BUILDING): (150, 160, 175), int(Material.VEHICLE): (90, 80, 70),
            int(Material.VEGETATION): (45, 100, 55), int(Material.METAL): (120, 120, 125),
            int(Material.PEDESTRIAN): (60, 70, 90)}
_CAR_BGR = np.array([[30, 30, 30], [200, 200, 205], [40, 40, 160], [150, 90, 40], [120, 120, 120], [20, 60, 20]],
                    dtype=np.float64)
PAINT_BGR = 232.0
TEX_CELL_M = 0.04  # world-fixed grain texture: 256 x 256 cells of 4 cm (a 10.24 m tile)
_F16_TO_F32 = np.nan_to_num(np.arange(65536, dtype=np.uint16).view(np.float16).astype(np.float32), posinf=1e4,
                            neginf=-1e4)
_SHADE = np.linspace(0.82, 1.18, 256, dtype=np.float32).reshape(1, 256)  # grain -> asphalt brightness
# grain -> paint left x 255: worn where the grain is low
_WEAR = np.round(np.clip(np.linspace(-0.35, 1.75, 256), 0.15, 1.0) * 255).astype(np.uint8).reshape(1, 256)


@dataclass(frozen=True)
class ImageCameraConfig:
    """One camera: name (topics /sensing/camera/<name>/...), image size, optics and mount on base_link."""

    name: str = "camera0"
    width_px: int = 960
    height_px: int = 540
    hfov_deg: float = 90.0
    k1: float = -0.05
    k2: float = 0.01
    mount_xyz_m: tuple[float, float, float] = (1.9, 0.0, 1.45)
    yaw_deg: float = 0.0  # + = to the left
    pitch_deg: float = 4.0  # + = tilted down
    max_range_m: float = 90.0

    def __post_init__(self) -> None:
        if not 20.0 <= self.hfov_deg <= 120.0:
            raise ConfigError(f"camera hfov {self.hfov_deg} deg is outside 20..120")
        if self.width_px < 32 or self.height_px < 32 or self.width_px * self.height_px > 4096 * 3072:
            raise ConfigError(f"camera image size {self.width_px}x{self.height_px} is outside 32x32..4096x3072")
        if self.mount_xyz_m[2] <= 0.3:
            raise ConfigError("camera must be mounted above 0.3 m")

    @property
    def frame_id(self) -> str:
        """The optical frame's id (z forward, x right, y down)."""
        return f"camera_{self.name}/camera_optical_link"

    @property
    def model(self) -> CameraModel:
        """Intrinsics as published in CameraInfo (square pixels, principal point at the centre)."""
        f = 0.5 * self.width_px / math.tan(math.radians(0.5 * self.hfov_deg))
        k = np.array([[f, 0.0, 0.5 * (self.width_px - 1)], [0.0, f, 0.5 * (self.height_px - 1)], [0.0, 0.0, 1.0]])
        return CameraModel(self.width_px, self.height_px, k, (self.k1, self.k2, 0.0, 0.0, 0.0), "plumb_bob")

    @property
    def base_T_optical(self) -> SE3:
        """base_link -> optical frame, as written to /tf_static."""
        yaw, pitch = math.radians(self.yaw_deg), math.radians(self.pitch_deg)
        fwd = np.array([math.cos(pitch) * math.cos(yaw), math.cos(pitch) * math.sin(yaw), -math.sin(pitch)])
        left = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
        up = np.cross(fwd, left)
        return SE3(np.column_stack([-left, -up, fwd]), np.array(self.mount_xyz_m, dtype=np.float64))


@dataclass(frozen=True)
class CameraRigConfig:
    """The cameras a drive writes, their rate and JPEG quality."""

    cameras: tuple[ImageCameraConfig, ...] = field(default_factory=lambda: (ImageCameraConfig(),))
    hz: int = 10
    jpeg_quality: int = 80

    @classmethod
    def preset(cls, kind: str, hz: int = 10, width_px: int = 960, height_px: int = 540) -> CameraRigConfig:
        """``front`` (camera0, 90 deg) or ``ring`` (camera0..camera5 every 60 deg, 70 deg each, on the roof)."""
        if kind == "front":
            return cls((ImageCameraConfig(width_px=width_px, height_px=height_px),), hz)
        if kind == "ring":
            cams = tuple(ImageCameraConfig(name, width_px, height_px, 70.0, mount_xyz_m=(1.4, 0.0, 1.9),
                                           yaw_deg=60.0 * i, pitch_deg=8.0) for i, name in enumerate(RING_NAMES))
            return cls(cams, hz)
        raise ConfigError(f"unknown camera rig {kind!r}", hint="use front, ring or none")


def _tileable_noise(rng: np.random.Generator, n: int, sigma_cells: float) -> Float32Array:
    """(n, n) zero-mean unit-std noise, smoothed by a Gaussian of ``sigma_cells`` and seamless when tiled."""
    white = rng.normal(0.0, 1.0, (n, n))
    f = np.fft.fftfreq(n)
    g = np.exp(-2.0 * (math.pi * sigma_cells) ** 2 * (f[:, None] ** 2 + f[None, :] ** 2))
    out = np.real(np.fft.ifft2(np.fft.fft2(white) * g))
    return np.asarray((out - out.mean()) / max(float(out.std()), 1e-9), dtype=np.float32)


def _texture() -> UInt8Array:
    """Asphalt grain, fine and blotchy (the blotches also wear the paint), seamless, the same in every drive.

    256 x 256 cells of ``TEX_CELL_M``, padded to 257 by one wrapped row and column.
    """
    rng = np.random.default_rng(20240611)
    grain = _tileable_noise(rng, 256, 0.7) * 0.5 + _tileable_noise(rng, 256, 5.0) * 0.5
    tex = np.clip(128 + 45 * grain, 0, 255).astype(np.uint8)
    return np.ascontiguousarray(np.pad(tex, ((0, 1), (0, 1)), mode="wrap"))


def _sample_tiled(tex: UInt8Array, mx: Float32Array, my: Float32Array, scale: float, ox: float,
                  oy: float) -> UInt8Array:
    """The seamless texture at world-fixed coordinates ``m * scale + o``.

    Wrapped into range first: a small texture stays in cache, and remap's border path runs ten times slower.
    """
    n = np.float32(tex.shape[0] - 1)
    tx = cv2.addWeighted(mx, scale, mx, 0.0, ox)
    ty = cv2.addWeighted(my, scale, my, 0.0, oy)
    tx -= np.floor(tx * (np.float32(1.0) / n)) * n
    ty -= np.floor(ty * (np.float32(1.0) / n)) * n
    return np.asarray(cv2.remap(tex, tx, ty, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE), dtype=np.uint8)


class ImageCamera:
    """Renders one camera's images; the per-pixel ground rays are computed once."""

    def __init__(self, config: ImageCameraConfig) -> None:
        self.config = config
        self.model = config.model
        self.base_T_optical = config.base_T_optical
        h, w = config.height_px, config.width_px
        v, u = np.mgrid[0:h, 0:w]
        rays = self.model.rays(u.astype(np.float64), v.astype(np.float64)) @ self.base_T_optical.rotation.T
        mz = config.mount_xyz_m[2]
        down = rays[:, 2] < -1e-4
        t = np.where(down, mz / np.maximum(-rays[:, 2], 1e-4), np.inf)
        gx = config.mount_xyz_m[0] + t * rays[:, 0]
        gy = config.mount_xyz_m[1] + t * rays[:, 1]
        rng_m = np.where(down, t * np.hypot(rays[:, 0], rays[:, 1]), np.inf)
        ground = rng_m < config.max_range_m
        far = config.max_range_m
        haze = np.where(ground, np.clip((rng_m - 0.45 * far) / (0.55 * far), 0.0, 1.0), 1.0)
        # ground hits relative to the camera's foot point; off-ground pixels sample nothing
        self.dgx = np.where(ground, gx - config.mount_xyz_m[0], -1e5).reshape(h, w).astype(np.float32)
        self.dgy = np.where(ground, gy - config.mount_xyz_m[1], -1e5).reshape(h, w).astype(np.float32)
        self.keep = (1.0 - haze).reshape(h, w).astype(np.float32)
        self.keep_paint = self.keep * np.float32(PAINT_BGR)
        elev = np.arcsin(np.clip(rays[:, 2] / np.linalg.norm(rays, axis=1), -1, 1)).reshape(h, w)
        horizon = np.clip(elev / 0.6, 0.0, 1.0)[..., None]
        sky = (1 - horizon) * np.array([215.0, 210.0, 205.0]) + horizon * np.array([200.0, 150.0, 110.0])
        self.sky_hazed = np.clip(np.round(sky * haze.reshape(h, w, 1)), 0, 255).astype(np.uint8)
        k = self.model.k
        r2 = ((u - k[0, 2]) / k[0, 0]) ** 2 + ((v - k[1, 2]) / k[1, 1]) ** 2
        vignette = np.round(128.0 / (1.0 + 0.22 * r2) ** 2).astype(np.uint8)  # x 1/128 in render
        self.vignette3 = np.ascontiguousarray(np.repeat(vignette[..., None], 3, axis=2))

    def render(self, scene: Scene, tex: UInt8Array, map_T_base: SE3, boxes: FloatArray, exposure: float,
               noise: tuple[UInt8Array, UInt8Array], speed_mps: float) -> UInt8Array:
        """The (H, W, 3) BGR image seen from ``map_T_base`` (boxes: Scene rows, static and dynamic)."""
        cfg = self.config
        res, (ox, oy) = scene.resolution_m, scene.origin_m
        yaw = map_T_base.yaw_rad
        c, s = math.cos(yaw), math.sin(yaw)
        bz = float(map_T_base.translation[2])
        cam = map_T_base.apply(np.array([cfg.mount_xyz_m]))[0]
        cmx, cmy = (cam[0] - ox) / res - 0.5, (cam[1] - oy) / res - 0.5  # scene raster pixel of the camera
        # flat-ground hit points relative to the camera, in scene raster pixels
        rx = _f32(cv2.addWeighted(self.dgx, c / res, self.dgy, -s / res, 0.0))
        ry = _f32(cv2.addWeighted(self.dgx, s / res, self.dgy, c / res, 0.0))
        # the height field: the ray meets the plane at the sampled ground height instead (one step)
        z16 = cv2.remap(scene.ground_z_m.view(np.uint16), rx + np.float32(cmx), ry + np.float32(cmy),
                        cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)
        lut = np.maximum(np.float32(1.0 + bz / cfg.mount_xyz_m[2]) - _F16_TO_F32 * np.float32(1 / cfg.mount_xyz_m[2]),
                         np.float32(0.05))  # float16 z -> ray scale through a table: astype runs 6x slower
        scale = np.take(lut, np.asarray(z16, dtype=np.uint16))
        rx *= scale
        rx += np.float32(cmx)
        ry *= scale
        ry += np.float32(cmy)
        mat = cv2.remap(scene.material, rx, ry, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        paint = cv2.remap(scene.paint, rx, ry, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        k = res / TEX_CELL_M
        grain = _sample_tiled(tex, rx, ry, k, (ox / res + 0.5) * k, (oy / res + 0.5) * k)
        # colour in uint8, 3 channels only where needed (memory traffic is what a frame costs)
        alpha = _f32(cv2.multiply(paint, cv2.LUT(grain, _WEAR), dtype=cv2.CV_32F, scale=1 / (255.0 * 255.0)))
        shade = _f32(cv2.LUT(grain, _SHADE)) * self.keep
        factor = cv2.convertScaleAbs(shade - alpha * shade, alpha=128.0)  # x 1/128 below
        add = cv2.convertScaleAbs(alpha * self.keep_paint)
        img = np.asarray(cv2.multiply(cv2.LUT(cv2.merge([mat, mat, mat]), _GROUND_LUT),
                                      cv2.merge([factor, factor, factor]), scale=1 / 128.0), dtype=np.uint8)
        cv2.add(img, cv2.merge([add, add, add]), dst=img)
        cv2.add(img, self.sky_hazed, dst=img)
        self._boxes(img, boxes, map_T_base)
        cv2.multiply(img, self.vignette3, dst=img, scale=exposure / 128.0)
        cv2.add(img, noise[0], dst=img)  # the positive and the negative part of the noise
        cv2.subtract(img, noise[1], dst=img)
        if speed_mps > 6.0:  # a little vertical smear of the near ground
            lower = img[img.shape[0] // 2:]
            lower[:] = cv2.blur(lower, (1, 2 if speed_mps < 12.0 else 3))
        return np.asarray(img, dtype=np.uint8)

    def _boxes(self, img: UInt8Array, boxes: FloatArray, map_T_base: SE3) -> None:
        """Paint the boxes' silhouettes (convex hulls of their corners in front of the camera), far to near."""
        if len(boxes) == 0:
            return
        opt_T_map = map_T_base.compose(self.base_T_optical).inverse()
        cam_xy = map_T_base.apply(np.array([self.config.mount_xyz_m]))[0, :2]
        dist = np.hypot(boxes[:, 0] - cam_xy[0], boxes[:, 1] - cam_xy[1]) - 0.5 * np.hypot(boxes[:, 3], boxes[:, 4])
        sel = np.flatnonzero(dist < self.config.max_range_m)
        if len(sel) == 0:
            return
        b = boxes[sel]
        sx = np.array([1, 1, -1, -1, 1, 1, -1, -1]) * 0.5
        sy = np.array([1, -1, -1, 1, 1, -1, -1, 1]) * 0.5
        cy, sy_ = np.cos(b[:, 2])[:, None], np.sin(b[:, 2])[:, None]
        lx, ly = b[:, 3:4] * sx, b[:, 4:5] * sy
        xs = b[:, 0:1] + cy * lx - sy_ * ly
        ys = b[:, 1:2] + sy_ * lx + cy * ly
        zs = np.where(np.arange(8) < 4, b[:, 5:6], b[:, 6:7])
        pts = np.stack([xs, ys, zs], axis=2) @ opt_T_map.rotation.T + opt_T_map.translation  # (N, 8, 3)
        near, w, h = 1.0, self.config.width_px, self.config.height_px
        front: np.ndarray = pts[:, :, 2] >= near
        u, v, _ = self.model.project(pts.reshape(-1, 3), min_z_m=near - 1e-6)
        u, v = u.reshape(-1, 8), v.reshape(-1, 8)
        inside = front.all(axis=1) & (u.max(axis=1) >= 0) & (u.min(axis=1) <= w) & (v.max(axis=1) >= 0) & (
            v.min(axis=1) <= h)
        partial = np.asarray(front.any(axis=1) & ~front.all(axis=1), dtype=bool)
        for i in np.flatnonzero(inside | partial)[np.argsort(-dist[sel][inside | partial], kind="stable")]:
            if partial[i]:
                q = _clip_near(pts[i], near)
                qu, qv, _ = self.model.project(q, min_z_m=near - 1e-6)
                if qu.max() < 0 or qu.min() > w or qv.max() < 0 or qv.min() > h:
                    continue
                uv = np.column_stack([qu, qv])
            else:
                uv = np.column_stack([u[i], v[i]])
            hull = cv2.convexHull(np.round(uv * 16).astype(np.int32))
            cv2.fillConvexPoly(img, hull, _box_colour(b[i]), lineType=cv2.LINE_8, shift=4)


def _f32(a: object) -> Float32Array:
    return np.asarray(a, dtype=np.float32)


_EDGES = np.array([[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]])


def _clip_near(p: FloatArray, near: float) -> FloatArray:
    """The corners of a box in front of the plane z = near plus where its edges cross that plane."""
    a, b = p[_EDGES[:, 0]], p[_EDGES[:, 1]]
    cross = (a[:, 2] - near) * (b[:, 2] - near) < 0
    t = (near - a[cross, 2]) / (b[cross, 2] - a[cross, 2])
    hits = a[cross] + t[:, None] * (b[cross] - a[cross])
    hits[:, 2] = near
    return np.concatenate([p[p[:, 2] >= near], hits])


def _box_colour(row: FloatArray) -> tuple[float, float, float]:
    """A flat colour per box, varied deterministically by its position."""
    h = (math.sin(row[0] * 12.9898 + row[1] * 78.233) * 43758.5453) % 1.0
    mat = int(row[7])
    if mat == int(Material.VEHICLE):
        col = _CAR_BGR[int(h * len(_CAR_BGR)) % len(_CAR_BGR)]
    else:
        col = np.array(_BOX_BGR.get(mat, (128, 128, 128)), dtype=np.float64) * (0.75 + 0.4 * h)
    return float(col[0]), float(col[1]), float(col[2])


class CameraRig:
    """The drive's cameras: renders, encodes and writes their images, CameraInfo and /tf_static.

    Its random draws (exposure drift, noise frames) come from its own seeded generator, so adding cameras to a
    drive leaves every other sensor's output unchanged.
    """

    def __init__(self, config: CameraRigConfig, seed: int) -> None:
        self.config = config
        self.cameras = [ImageCamera(c) for c in config.cameras]
        self.rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xCA3E7A]))
        self.texture = _texture()
        self._log_gain = np.zeros(len(self.cameras))
        self._noise: dict[tuple[int, int], list[tuple[UInt8Array, UInt8Array]]] = {}
        self.images = 0
        self.bytes = 0

    def _noise_frame(self, h: int, w: int) -> tuple[UInt8Array, UInt8Array]:
        bank = self._noise.get((h, w))
        if bank is None:  # a few frames of sensor noise, reused in random order (1.5M normals cost 15 ms)
            bank = []
            for _ in range(4):
                n = np.round(self.rng.normal(0.0, 2.5, (h, w, 3)))
                bank.append((np.clip(n, 0, 255).astype(np.uint8), np.clip(-n, 0, 255).astype(np.uint8)))
            self._noise[(h, w)] = bank
        return bank[int(self.rng.integers(len(bank)))]

    def write_static(self, writer: LogWriter, stamp_ns: int) -> None:
        """/tf_static base_link -> camera_<name>/camera_optical_link for every camera."""
        for cam in self.cameras:
            writer.write_static_tf(stamp_ns, "base_link", cam.config.frame_id, cam.base_T_optical)

    def render(self, scene: Scene, map_T_base: SE3, boxes: FloatArray, speed_mps: float) -> list[UInt8Array]:
        """One BGR image per camera (the exposure of each drifts slowly, about +-12 %)."""
        rho = 0.97
        step = math.sqrt(1 - rho * rho) * 0.12 * self.rng.normal(size=len(self.cameras))
        self._log_gain = rho * self._log_gain + step
        out = []
        for cam, g in zip(self.cameras, self._log_gain, strict=True):
            noise = self._noise_frame(cam.config.height_px, cam.config.width_px)
            out.append(cam.render(scene, self.texture, map_T_base, boxes, math.exp(float(g)), noise, speed_mps))
        return out

    def write(self, writer: LogWriter, stamp_ns: int, scene: Scene, map_T_base: SE3, boxes: FloatArray,
              speed_mps: float) -> None:
        """Render every camera and write its JPEG CompressedImage and CameraInfo at ``stamp_ns``."""
        for cam, img in zip(self.cameras, self.render(scene, map_T_base, boxes, speed_mps), strict=True):
            ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(self.config.jpeg_quality)])
            if not ok:  # pragma: no cover - cv2 encodes any uint8 image
                raise ConfigError("JPEG encoding failed")
            data = buf.tobytes()
            writer.write_compressed_image(cam.config.name, stamp_ns, cam.config.frame_id, data, "jpeg")
            writer.write_camera_info(cam.config.name, stamp_ns, cam.config.frame_id, cam.model)
            self.images += 1
            self.bytes += len(data)


def scene_boxes_now(scene: Scene, dynamic: FloatArray | None) -> FloatArray:
    """The scene's boxes, its tree trunks as thin boxes, and the traffic's boxes (all Scene box rows)."""
    parts = [scene.boxes]
    cyl = scene.cylinders
    if len(cyl):
        d = 2 * cyl[:, 2]
        parts.append(np.column_stack([cyl[:, 0], cyl[:, 1], np.zeros(len(cyl)), d, d, np.zeros(len(cyl)),
                                      cyl[:, 3], cyl[:, 4]]))
    if dynamic is not None and len(dynamic):
        parts.append(np.asarray(dynamic, dtype=np.float64).reshape(-1, 8))
    return np.concatenate(parts) if len(parts) > 1 else scene.boxes


def rig_config(kind: str, hz: int, rig: CameraRigConfig | None, lidar_hz: int) -> CameraRigConfig | None:
    """The drive's camera rig: ``rig`` when given, else the ``kind`` preset (none: no images) at ``hz``."""
    if rig is None and kind == "none":
        return None
    out = rig if rig is not None else CameraRigConfig.preset(kind, hz)
    if out.hz <= 0 or lidar_hz % out.hz:
        raise ConfigError(f"camera image rate {out.hz} Hz must divide the lidar rate {lidar_hz} Hz",
                          hint="images are rendered on lidar ticks")
    if not 10 <= out.jpeg_quality <= 100:
        raise ConfigError(f"JPEG quality {out.jpeg_quality} is outside 10..100")
    if len({c.name for c in out.cameras}) != len(out.cameras):
        raise ConfigError("camera names must be unique")
    return out
