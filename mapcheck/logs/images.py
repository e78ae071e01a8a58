"""Camera images and calibrations: CameraInfo -> CameraModel, Image / CompressedImage -> numpy, CameraImage.

``CameraModel`` is a pinhole with ``plumb_bob`` / ``rational_polynomial`` (k1 k2 p1 p2 k3 [k4 k5 k6]) or
``equidistant`` (fisheye k1..k4) distortion, as CameraInfo gives them (K, D; pixel centres at integers, the
OpenCV and ROS convention). Points are in the camera's optical frame: z forward, x right, y down. Images are
decoded to uint8 BGR (H, W, 3) or mono (H, W); JPEG/PNG through ``cv2.imdecode`` (cv2 is imported lazily).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

from mapcheck.errors import LogError
from mapcheck.geo import SE3
from mapcheck.typing import FloatArray, UInt8Array

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
IMAGE_TYPES = (COMPRESSED_IMAGE, IMAGE)
DISTORTION_MODELS = ("plumb_bob", "rational_polynomial", "equidistant", "none", "")


def autoware_camera_topics(name: str) -> tuple[str, str]:
    """(compressed image topic, camera_info topic) of camera ``name`` as Autoware records them."""
    return f"/sensing/camera/{name}/image_rect_color/compressed", f"/sensing/camera/{name}/camera_info"


@dataclass(frozen=True)
class CameraModel:
    """Intrinsics of one camera: ``k`` (3, 3), distortion coefficients ``d``, image size."""

    width: int
    height: int
    k: FloatArray
    d: tuple[float, ...] = ()
    distortion: str = "plumb_bob"

    def __post_init__(self) -> None:
        k = np.asarray(self.k, dtype=np.float64).reshape(3, 3)
        if not np.isfinite(k).all() or k[0, 0] <= 0 or k[1, 1] <= 0:
            raise LogError(f"camera matrix K {k.ravel().tolist()} has no positive focal lengths")
        if self.width <= 0 or self.height <= 0:
            raise LogError(f"camera image size {self.width}x{self.height} is empty")
        if self.distortion not in DISTORTION_MODELS:
            raise LogError(f"distortion model {self.distortion!r} is not supported",
                           hint="supported: plumb_bob, rational_polynomial, equidistant")
        if not all(math.isfinite(v) for v in self.d):
            raise LogError("distortion coefficients are not finite")
        object.__setattr__(self, "k", k)

    @cached_property
    def r2_max(self) -> float:
        """1.5 x the largest undistorted r^2 = (x/z)^2 + (y/z)^2 inside the image.

        Beyond it the radial polynomial is held constant, so that points far off the image cannot fold back in.
        """
        w, h = self.width - 1, self.height - 1
        edge = np.array([[0, 0], [w, 0], [0, h], [w, h], [w / 2, 0], [w / 2, h], [0, h / 2], [w, h / 2]])
        rays = self.rays(edge[:, 0], edge[:, 1])
        return 1.5 * float(np.max(rays[:, 0] ** 2 + rays[:, 1] ** 2))

    @property
    def hfov_rad(self) -> float:
        """Horizontal field of view of the undistorted pinhole."""
        return 2.0 * math.atan(0.5 * self.width / float(self.k[0, 0]))

    def distort(self, x: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Normalized undistorted (x/z, y/z) -> normalized distorted coordinates."""
        d = list(self.d) + [0.0] * (8 - len(self.d))
        if self.distortion in ("none", "") or not any(self.d):
            return x, y
        if self.distortion == "equidistant":  # monotonic in the angle: nothing folds back
            r = np.sqrt(x * x + y * y)
            th = np.arctan(r)
            t2 = th * th
            thd = th * (1 + t2 * (d[0] + t2 * (d[1] + t2 * (d[2] + t2 * d[3]))))
            s = np.where(r > 1e-9, thd / np.maximum(r, 1e-9), 1.0)
            return x * s, y * s
        r2 = np.minimum(x * x + y * y, self.r2_max)
        k1, k2, p1, p2, k3, k4, k5, k6 = d[:8]
        radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return xd, yd

    def project(self, p_opt: FloatArray, min_z_m: float = 0.05) -> tuple[FloatArray, FloatArray, np.ndarray]:
        """(u, v, ok) pixel coordinates of (N, 3) optical-frame points; ok: in front and inside the image."""
        p = np.asarray(p_opt, dtype=np.float64).reshape(-1, 3)
        z = p[:, 2]
        front = z > min_z_m
        zs = np.where(front, z, 1.0)
        xd, yd = self.distort(p[:, 0] / zs, p[:, 1] / zs)
        k = self.k
        u = k[0, 0] * xd + k[0, 1] * yd + k[0, 2]
        v = k[1, 1] * yd + k[1, 2]
        ok = front & (u > -0.5) & (u < self.width - 0.5) & (v > -0.5) & (v < self.height - 0.5)
        return u, v, ok

    def rays(self, u: FloatArray, v: FloatArray) -> FloatArray:
        """(N, 3) optical-frame rays (z = 1) through pixels (u, v): the distortion undone."""
        import cv2

        pts = np.column_stack([np.ravel(u), np.ravel(v)]).astype(np.float64).reshape(-1, 1, 2)
        d = np.asarray(self.d, dtype=np.float64)
        if self.distortion == "equidistant":
            xy = cv2.fisheye.undistortPoints(pts, self.k, np.resize(d, 4))
        elif self.distortion in ("none", "") or not d.any():
            xy = (pts - self.k[:2, 2]) / np.array([self.k[0, 0], self.k[1, 1]])
        else:
            crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-9)
            xy = cv2.undistortPoints(pts, self.k, d, None, None, None, crit)
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        return np.column_stack([xy, np.ones(len(xy))])


@dataclass(frozen=True)
class CameraImage:
    """One decoded camera image with what projecting it needs.

    ``image`` uint8 (H, W, 3) BGR or (H, W) mono; ``map_T_base`` the ego pose at the image's stamp,
    ``base_T_camera`` the extrinsic of the optical frame ``frame_id`` (z forward, x right, y down).
    """

    camera: str
    topic: str
    stamp_ns: int
    frame_id: str
    image: UInt8Array
    model: CameraModel
    base_T_camera: SE3
    map_T_base: SE3


def _field(msg: Any, *names: str) -> Any:  # noqa: ANN401 - ROS 1 (K, D) and ROS 2 (k, d) names
    for n in names:
        if hasattr(msg, n):
            return getattr(msg, n)
    raise LogError(f"CameraInfo has no field {names[0]}")


def camera_model(msg: Any) -> CameraModel:  # noqa: ANN401 - a rosbags message
    """sensor_msgs/CameraInfo -> CameraModel (LogError when it is unusable: zero K, unknown distortion)."""
    k = np.asarray(_field(msg, "k", "K"), dtype=np.float64)
    d = tuple(float(v) for v in np.asarray(_field(msg, "d", "D"), dtype=np.float64))
    model = str(msg.distortion_model).strip().lower()
    if model in ("", "none") and any(d):
        model = "plumb_bob"
    if k.size != 9:
        raise LogError(f"CameraInfo K has {k.size} values")
    bx, by = max(int(msg.binning_x), 1), max(int(msg.binning_y), 1)
    if bx > 1 or by > 1:  # K describes the full-resolution sensor
        k = k.reshape(3, 3) * np.array([[1 / bx], [1 / by], [1.0]])
    return CameraModel(int(msg.width), int(msg.height), k.reshape(3, 3), d, model)


_RAW_ENCODINGS = {
    "bgr8": (3, None), "rgb8": (3, "RGB2BGR"), "bgra8": (4, "BGRA2BGR"), "rgba8": (4, "RGBA2BGR"),
    "mono8": (1, None), "8uc1": (1, None), "8uc3": (3, None),
    "bayer_rggb8": (1, "BayerBG2BGR"), "bayer_bggr8": (1, "BayerRG2BGR"),  # OpenCV names the pattern one
    "bayer_gbrg8": (1, "BayerGR2BGR"), "bayer_grbg8": (1, "BayerGB2BGR"),  # pixel on, as cv_bridge does
}


def decode_raw(msg: Any) -> UInt8Array:  # noqa: ANN401 - a rosbags message
    """sensor_msgs/Image (rgb8, bgr8, rgba8, bgra8, mono8, mono16, bayer_*8) -> uint8 BGR or mono."""
    import cv2

    enc = str(msg.encoding).strip().lower()
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8)
    if enc in ("mono16", "16uc1"):
        if step < 2 * w or data.size < step * h:
            raise LogError(f"Image {w}x{h} {enc} has {data.size} bytes, step {step}")
        rows = data[: step * h].reshape(h, step)[:, : 2 * w]
        img16 = rows.copy().view(">u2" if int(msg.is_bigendian) else "<u2").reshape(h, w)
        return np.asarray(img16 >> 8, dtype=np.uint8)
    if enc not in _RAW_ENCODINGS:
        raise LogError(f"image encoding {enc!r} is not supported",
                       hint="supported: rgb8, bgr8, rgba8, bgra8, mono8, mono16, bayer_rggb8 (and other bayer_*8)")
    ch, conv = _RAW_ENCODINGS[enc]
    if w <= 0 or h <= 0 or step < ch * w or data.size < step * h:
        raise LogError(f"Image {w}x{h} {enc} has {data.size} bytes, step {step}")
    rows = data[: step * h].reshape(h, step)
    img = np.ascontiguousarray(rows[:, : ch * w].reshape(h, w, ch) if ch > 1 else rows[:, :w])
    if conv is not None:
        return np.asarray(cv2.cvtColor(img, getattr(cv2, f"COLOR_{conv}")), dtype=np.uint8)
    return img


def decode_compressed(msg: Any) -> UInt8Array:  # noqa: ANN401 - a rosbags message
    """sensor_msgs/CompressedImage (JPEG, PNG, any format cv2.imdecode reads) -> uint8 BGR or mono."""
    import cv2

    fmt = str(msg.format).lower()
    if "compresseddepth" in fmt:
        raise LogError(f"compressed depth images ({msg.format!r}) are not camera images")
    data = np.asarray(msg.data, dtype=np.uint8)
    if data.size == 0:
        raise LogError("CompressedImage has no data")
    decoded = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    if decoded is None or decoded.size == 0:
        raise LogError(f"CompressedImage ({msg.format or 'no format'}, {data.size} bytes) cannot be decoded")
    img = np.asarray(decoded)
    if img.dtype == np.uint16:
        img = (img.astype(np.uint16) >> 8).astype(np.uint8)
    if img.ndim == 3 and img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    return np.asarray(img, dtype=np.uint8)


def decode_image(msg: Any, msgtype: str) -> UInt8Array:  # noqa: ANN401 - a rosbags message
    """An Image or CompressedImage -> uint8 BGR (H, W, 3) or mono (H, W); LogError when it cannot be."""
    if msgtype.endswith("CompressedImage"):
        return decode_compressed(msg)
    return decode_raw(msg)
