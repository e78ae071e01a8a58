"""Camera topics of a log (which image topic and CameraInfo belong to which camera) and the replay's camera feed.

A camera is an Image or CompressedImage topic ``<prefix>/<image_rect_color|image_raw|...>[/compressed]`` with
its CameraInfo at ``<prefix>/camera_info``; its name is the last part of the prefix (``camera0`` for
``/sensing/camera/camera0/image_rect_color/compressed``). One image topic per camera is used, rectified colour
before raw and compressed before raw pixels. The ``autoware`` and ``mapcheck`` presets take only
``/sensing/camera/<name>/(image_rect_color|image_raw)[/compressed]``; ``auto`` takes any camera-like topic.

``CameraFeed`` keeps the undecoded images that arrived since the last frame and, when a sweep becomes a frame,
decodes the newest image of each camera stamped at or before it, with the ego pose interpolated at the image's
own stamp and the extrinsic base_link -> optical frame from the tf tree. What cannot be used is an issue:
``camera_info_missing``, ``camera_extrinsic_missing``, ``image_decode_error``.
"""

from __future__ import annotations

import re
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from mapcheck.errors import LogError
from mapcheck.logs import adapters
from mapcheck.logs.images import CAMERA_INFO, IMAGE_TYPES, CameraImage, CameraModel, camera_model, decode_image
from mapcheck.logs.issues import IssueLog
from mapcheck.logs.poses import PoseTrack, TfTree

IMAGE_SUFFIXES = ("image_rect_color", "image_rect", "image_color", "image_raw", "image_mono", "image")
PRESET_CAMERA = re.compile(r"^/sensing/camera/([^/]+)/(image_rect_color|image_raw)(/compressed)?$")
_NOT_CAMERA = re.compile(r"depth|disparity|theora|compresseddepth|thermal_raw", re.IGNORECASE)
_PENDING_MAX = 16  # undecoded images kept per camera while sweeps wait for their poses


@dataclass(frozen=True)
class CameraTopics:
    """One camera: its name, the image topic used (and its type) and its CameraInfo topic (None: none)."""

    name: str
    image_topic: str
    image_type: str
    info_topic: str | None

    def to_dict(self) -> dict[str, object]:
        """JSON-ready form."""
        return {"name": self.name, "image_topic": self.image_topic, "image_type": self.image_type,
                "info_topic": self.info_topic}


def _split(topic: str) -> tuple[str, int] | None:
    """(camera prefix, preference rank) of an image topic; None when the name is not camera-like."""
    parts = [p for p in topic.split("/") if p]
    compressed = bool(parts) and parts[-1] == "compressed"
    if compressed:
        parts = parts[:-1]
    if not parts:
        return None
    rank = IMAGE_SUFFIXES.index(parts[-1]) if parts[-1] in IMAGE_SUFFIXES else len(IMAGE_SUFFIXES)
    if rank < len(IMAGE_SUFFIXES):
        parts = parts[:-1]
    prefix = "/" + "/".join(parts)
    return prefix, 2 * rank + (0 if compressed else 1)


def find_cameras(types: Mapping[str, str], preset: str) -> tuple[CameraTopics, ...]:
    """The log's cameras (sorted by name); ``preset`` autoware/mapcheck: only /sensing/camera/<name>/ topics."""
    best: dict[str, tuple[int, str]] = {}
    for topic in sorted(types):
        if types[topic] not in IMAGE_TYPES or _NOT_CAMERA.search(topic):
            continue
        if preset != "auto" and not PRESET_CAMERA.match(topic):
            continue
        split = _split(topic)
        if split is None:
            continue
        prefix, rank = split
        if prefix not in best or rank < best[prefix][0]:
            best[prefix] = (rank, topic)
    names: dict[str, int] = {}
    for prefix in best:
        base = prefix.rstrip("/").rsplit("/", 1)[-1] or "camera"
        names[base] = names.get(base, 0) + 1
    out = []
    for prefix, (_, topic) in best.items():
        base = prefix.rstrip("/").rsplit("/", 1)[-1] or "camera"
        name = base if names[base] == 1 else prefix.strip("/").replace("/", "_")
        info = f"{prefix.rstrip('/')}/camera_info"
        out.append(CameraTopics(name, topic, types[topic], info if types.get(info) == CAMERA_INFO else None))
    return tuple(sorted(out, key=lambda c: c.name))


def stream_roles(cameras: tuple[CameraTopics, ...]) -> dict[str, str]:
    """Topic -> replay stream role (``image:<name>``, ``camera_info:<name>``) of the cameras with a CameraInfo."""
    out: dict[str, str] = {}
    for c in cameras:
        if c.info_topic is not None:
            out[c.image_topic] = f"image:{c.name}"
            out[c.info_topic] = f"camera_info:{c.name}"
    return out


@dataclass
class _Pending:
    stamp_ns: int
    log_ns: int
    msg: Any
    msgtype: str


class CameraFeed:
    """The replay's camera state: latest calibration per camera, images waiting for their frame, issues."""

    def __init__(self, cameras: tuple[CameraTopics, ...], issues: IssueLog, base_frame: str,
                 min_interval_ns: int = 0) -> None:
        self.cameras = {c.name: c for c in cameras}
        self.min_interval_ns = min_interval_ns  # [logs] camera_hz: an image this soon after the last used is skipped
        self.issues = issues
        self.base_frame = base_frame
        self.models: dict[str, tuple[CameraModel, str]] = {}
        self.pending: dict[str, deque[_Pending]] = {c.name: deque(maxlen=_PENDING_MAX) for c in cameras}
        self.used_ns: dict[str, int] = {}
        self._warned: set[tuple[str, str]] = set()
        self.decoded = 0
        for c in cameras:
            if c.info_topic is None:
                self._once(c.name, "camera_info_missing", f"camera {c.name} has no camera_info "
                           f"({c.image_topic} without a CameraInfo beside it): images ignored", c.image_topic)

    def _once(self, camera: str, kind: str, message: str, topic: str | None, severity: str = "warning") -> None:
        if (camera, kind) not in self._warned:
            self._warned.add((camera, kind))
            from mapcheck.logs.issues import ReplayIssue

            self.issues.add(ReplayIssue(kind, severity, message, topic=topic))

    def message(self, role: str, msg: Any, msgtype: str, log_ns: int) -> None:  # noqa: ANN401 - rosbags message
        """Take one camera message of the stream."""
        kind, name = role.split(":", 1)
        cam = self.cameras[name]
        if kind == "camera_info":
            try:
                self.models[name] = (camera_model(msg), adapters.frame(msg.header.frame_id))
            except (LogError, AttributeError, ValueError) as exc:
                self._once(name, "decode_error", f"{cam.info_topic}: camera_info of camera {name} is unusable "
                           f"({exc}); its images are ignored until a usable one arrives", cam.info_topic)
            return
        self.pending[name].append(_Pending(adapters.stamp_ns(msg, log_ns), log_ns, msg, msgtype))

    def take(self, stamp_ns: int, tree: TfTree, track: PoseTrack) -> dict[str, CameraImage]:
        """The newest image of each camera stamped at or before ``stamp_ns`` and after the last one taken.

        An image less than ``min_interval_ns`` after the last one taken is skipped, and never decoded.
        """
        out: dict[str, CameraImage] = {}
        for name, queue in self.pending.items():
            chosen = None
            while queue and queue[0].stamp_ns <= stamp_ns:
                chosen = queue.popleft()
            last = self.used_ns.get(name)
            if chosen is None or (last is not None and chosen.stamp_ns < last + max(self.min_interval_ns, 1)):
                continue
            self.used_ns[name] = chosen.stamp_ns
            image = self._image(name, chosen, tree, track)
            if image is not None:
                out[name] = image
        return out

    def _image(self, name: str, p: _Pending, tree: TfTree, track: PoseTrack) -> CameraImage | None:
        cam = self.cameras[name]
        if name not in self.models:
            self._once(name, "camera_info_missing", f"camera {name}: images before its first camera_info "
                       f"({cam.info_topic}) are ignored", cam.image_topic, "info")
            return None
        model, info_frame = self.models[name]
        frame_id = adapters.frame(p.msg.header.frame_id) or info_frame
        base_T_cam = tree.chain(self.base_frame, frame_id)
        if base_T_cam is None:
            self._once(name, "camera_extrinsic_missing", f"camera {name}: no {self.base_frame} -> {frame_id} "
                       "transform in /tf_static or /tf: images ignored", cam.image_topic)
            return None
        map_T_base, _, _ = track.interpolate(p.stamp_ns)
        if map_T_base is None:
            return None  # no pose at the image's stamp: the sweep's own pose issue says why
        try:
            pixels = decode_image(p.msg, p.msgtype)
        except Exception as exc:  # noqa: BLE001 - cv2 and numpy errors of a broken image are all a decode error
            why = exc.message if isinstance(exc, LogError) else f"{type(exc).__name__}: {exc}"
            self.issues.warn("image_decode_error", f"{cam.image_topic}: image at {p.stamp_ns / 1e9:.3f} s cannot "
                             f"be decoded ({why}); dropped", topic=cam.image_topic, stamp_ns=p.stamp_ns)
            return None
        fitted = self._fit(name, model, pixels)
        if fitted is None:
            return None
        self.decoded += 1
        return CameraImage(name, cam.image_topic, p.stamp_ns, frame_id, pixels, fitted, base_T_cam, map_T_base)

    def _fit(self, name: str, model: CameraModel, pixels: np.ndarray) -> CameraModel | None:
        """The calibration for an image of this size: as is, scaled when the image is resized evenly, or None."""
        h, w = pixels.shape[:2]
        if (w, h) == (model.width, model.height):
            return model
        sx, sy = w / model.width, h / model.height
        if abs(sx - sy) > 0.01:
            self._once(name, "camera_size_mismatch", f"camera {name}: images are {w}x{h}, its camera_info says "
                       f"{model.width}x{model.height}: images ignored", self.cameras[name].image_topic)
            return None
        k = model.k * np.array([[sx], [sy], [1.0]])
        k[0, 2], k[1, 2] = (model.k[0, 2] + 0.5) * sx - 0.5, (model.k[1, 2] + 0.5) * sy - 0.5
        return CameraModel(w, h, k, model.d, model.distortion)


def camera_facts(cam: CameraTopics, first: Mapping[str, tuple[Any, str]], tree: TfTree, base_frame: str, count: int,
                 duration_s: float) -> dict[str, object]:
    """What ``mapcheck inspect`` says of a camera.

    From its first image and CameraInfo (``first``: topic -> (message or None, type)) and the static tf tree.
    """
    out: dict[str, object] = {**cam.to_dict(), "count": count,
                              "rate_hz": count / duration_s if duration_s > 0 else 0.0}
    calibration = "ok"
    model: CameraModel | None = None
    frame_id = ""
    info = first.get(cam.info_topic or "")
    if cam.info_topic is None or info is None or info[0] is None:
        calibration = "no camera_info: images ignored"
    else:
        try:
            model = camera_model(info[0])
            frame_id = adapters.frame(info[0].header.frame_id)
        except (LogError, AttributeError, ValueError) as exc:
            calibration = f"unusable camera_info ({exc})"
    image = first.get(cam.image_topic)
    size = f"{model.width}x{model.height}" if model is not None else "?"
    if image is not None and image[0] is not None:
        frame_id = adapters.frame(image[0].header.frame_id) or frame_id
        try:
            h, w = decode_image(image[0], image[1]).shape[:2]
            size = f"{w}x{h}"
        except Exception as exc:  # noqa: BLE001 - reported, not raised
            out["first_image_error"] = str(exc)
    if calibration == "ok" and tree.chain(base_frame, frame_id) is None:
        calibration = f"no {base_frame} -> {frame_id} transform in /tf_static: images ignored"
    out.update({"size": size, "frame_id": frame_id, "calibration": calibration,
                "distortion": model.distortion if model is not None else None})
    return out
