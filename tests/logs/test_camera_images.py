"""Camera images in drive logs: CameraInfo, Image / CompressedImage decoding, tf extrinsics, issues, presets."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from mapcheck.commands.inspect_cmd import inspect_log
from mapcheck.config import Config
from mapcheck.grid.fusion import Fuser
from mapcheck.grid.spec import GridSpec
from mapcheck.logs import open_log
from mapcheck.logs.cameras import find_cameras
from mapcheck.logs.images import CameraModel, decode_raw
from mapcheck.logs.roles import resolve_roles
from tests.logs.camera_fixtures import SMALL, STOP_X_M, write_camera_log

COMPRESSED = "sensor_msgs/msg/CompressedImage"
RAW = "sensor_msgs/msg/Image"
INFO = "sensor_msgs/msg/CameraInfo"


def _fuse(path: Path) -> tuple[np.ndarray, float, list[str]]:
    """(markings channel, ego x, issue kinds) after fusing the whole log."""
    with open_log(path) as replay:
        fuser = Fuser(GridSpec())
        for frame in replay.frames(prefetch=False):
            fuser.update(frame)
        kinds = [i.kind for i in replay.issues]
    g = fuser.snapshot()
    return g.channel("markings"), float(g.map_T_ego.translation[0]), kinds


def _line_peak(mark: np.ndarray, ego_x: float) -> float:
    rc = GridSpec().ego_to_cell(np.array([[STOP_X_M - ego_x, 0.0]]))[0]
    r, c = int(rc[0]), int(rc[1])
    return float(mark[r - 2:r + 3, c - 3:c + 4].max())


@pytest.mark.parametrize("fmt,image", [("mcap", "jpeg"), ("sqlite3", "rgb8"), ("ros1", "jpeg"), ("mcap", "png")])
def test_a_log_with_images_camera_info_and_tf_static_replays_into_the_markings_channel(
        tmp_path: Path, fmt: str, image: str) -> None:
    path = write_camera_log(tmp_path / ("drive.bag" if fmt == "ros1" else f"drive.{fmt}"), fmt, image=image)
    with open_log(path) as replay:
        frames = list(replay.frames(prefetch=False))
        assert not replay.issues
    assert len(frames) == 6 and all(set(f.images) == {"camera0"} for f in frames)
    img = frames[2].images["camera0"]
    assert img.image.shape == (SMALL.height_px, SMALL.width_px, 3) and img.stamp_ns == frames[2].stamp_ns
    assert img.model.distortion == "plumb_bob" and np.allclose(img.model.k, SMALL.model.k)
    assert np.allclose(img.base_T_camera.matrix, SMALL.base_T_optical.matrix, atol=1e-9)
    assert np.allclose(img.map_T_base.matrix, frames[2].map_T_base.matrix)
    mark, ego_x, kinds = _fuse(path)
    assert _line_peak(mark, ego_x) > 0.5, "the painted stop line is in the markings channel"
    assert float(np.mean(mark > 0.5)) < 0.01


def test_prefetch_replays_images_like_the_in_process_replay(tmp_path: Path) -> None:
    path = write_camera_log(tmp_path / "drive.mcap", n=4)
    with open_log(path) as replay:
        a = list(replay.frames(prefetch=False))
        b = list(replay.frames(prefetch=True))
    assert [f.stamp_ns for f in a] == [f.stamp_ns for f in b]
    for fa, fb in zip(a, b, strict=True):
        assert np.array_equal(fa.images["camera0"].image, fb.images["camera0"].image)


def test_a_broken_jpeg_is_an_issue_counted_per_log_and_the_other_images_are_used(tmp_path: Path) -> None:
    path = write_camera_log(tmp_path / "drive.mcap", broken=(1, 3))
    with open_log(path) as replay:
        frames = list(replay.frames(prefetch=False))
        summary = replay.summary()
    assert len(frames) == 6, "no sweep is lost over a broken image"
    assert [len(f.images) for f in frames] == [1, 0, 1, 0, 1, 1]
    assert summary["issue_counts"]["image_decode_error"] == 2
    issue = next(i for i in summary["issues"] if i["kind"] == "image_decode_error")
    assert issue["topic"] == "/sensing/camera/camera0/image_rect_color/compressed"
    assert "cannot be decoded" in issue["message"]


def test_a_camera_without_camera_info_is_an_issue_and_its_images_are_ignored(tmp_path: Path) -> None:
    path = write_camera_log(tmp_path / "drive.mcap", n=3, camera_info=False)
    with open_log(path) as replay:
        frames = list(replay.frames(prefetch=False))
        issues = [i for i in replay.issues if i.kind == "camera_info_missing"]
    assert len(frames) == 3 and not any(f.images for f in frames)
    assert len(issues) == 1 and issues[0].message.startswith("camera camera0 has no camera_info")
    _, _, kinds = _fuse(path)
    assert "camera_info_missing" in kinds


def test_inspect_lists_cameras_with_size_rate_and_calibration(tmp_path: Path) -> None:
    ok = inspect_log([str(write_camera_log(tmp_path / "a.mcap", n=3))], Config.default())
    (cam,) = ok["cameras"]
    assert cam["name"] == "camera0" and cam["size"] == f"{SMALL.width_px}x{SMALL.height_px}"
    assert cam["calibration"] == "ok" and cam["info_topic"] == "/sensing/camera/camera0/camera_info"
    assert cam["count"] == 3 and cam["rate_hz"] > 0
    missing = inspect_log([str(write_camera_log(tmp_path / "b.mcap", n=2, camera_info=False))], Config.default())
    assert missing["cameras"][0]["calibration"].startswith("no camera_info")


def test_autoware_camera_topics_are_found_and_paired_with_their_camera_info() -> None:
    types = {
        "/sensing/camera/camera0/image_rect_color/compressed": COMPRESSED,
        "/sensing/camera/camera0/image_raw": RAW,
        "/sensing/camera/camera0/camera_info": INFO,
        "/sensing/camera/camera1/image_raw/compressed": COMPRESSED,
        "/sensing/camera/camera1/camera_info": INFO,
        "/sensing/camera/traffic_light/image_raw": RAW,
        "/front/depth/image_raw": RAW,
        "/usb_cam/image": RAW,
    }
    cfg = Config.default()
    aw = find_cameras(types, "autoware")
    assert [(c.name, c.image_topic, c.info_topic) for c in aw] == [
        ("camera0", "/sensing/camera/camera0/image_rect_color/compressed", "/sensing/camera/camera0/camera_info"),
        ("camera1", "/sensing/camera/camera1/image_raw/compressed", "/sensing/camera/camera1/camera_info"),
        ("traffic_light", "/sensing/camera/traffic_light/image_raw", None)]
    auto = {c.name: c for c in find_cameras(types, "auto")}
    assert set(auto) == {"camera0", "camera1", "traffic_light", "usb_cam"}  # no depth images
    assert resolve_roles(types, cfg.merged({"logs": {"preset": "autoware"}})).cameras == aw
    assert resolve_roles(types, cfg).cameras == tuple(sorted(auto.values(), key=lambda c: c.name))


def test_raw_encodings_decode_to_the_same_bgr_pixels() -> None:
    rng = np.random.default_rng(3)
    bgr = rng.integers(0, 256, (8, 10, 3), dtype=np.uint8)

    class Msg:
        def __init__(self, enc: str, data: np.ndarray, step: int) -> None:
            self.encoding, self.height, self.width, self.step = enc, 8, 10, step
            self.is_bigendian, self.data = 0, data.reshape(-1)

    assert np.array_equal(decode_raw(Msg("bgr8", bgr, 30)), bgr)
    assert np.array_equal(decode_raw(Msg("rgb8", np.ascontiguousarray(bgr[..., ::-1]), 30)), bgr)
    padded = np.zeros((8, 32), np.uint8)
    padded[:, :30] = bgr.reshape(8, 30)
    assert np.array_equal(decode_raw(Msg("bgr8", padded, 32)), bgr), "row padding (step) is cut off"
    gray = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    assert np.array_equal(decode_raw(Msg("mono8", gray, 10)), gray)
    # an RGGB mosaic of a flat colour demosaics back to that colour
    flat = np.zeros((8, 10), np.uint8)
    flat[0::2, 0::2], flat[0::2, 1::2], flat[1::2, 0::2], flat[1::2, 1::2] = 200, 100, 100, 30  # R G / G B
    out = decode_raw(Msg("bayer_rggb8", flat, 10))
    assert np.allclose(out[3:5, 3:7].reshape(-1, 3).mean(axis=0), (30, 100, 200), atol=2)


@pytest.mark.parametrize("distortion,d", [("plumb_bob", (-0.1, 0.02, 0.001, -0.001, 0.0)),
                                          ("equidistant", (0.05, -0.01, 0.002, 0.0))])
def test_camera_models_project_their_own_rays_back_onto_the_pixels(distortion: str, d: tuple[float, ...]) -> None:
    k = np.array([[500.0, 0, 479.5], [0, 500.0, 269.5], [0, 0, 1]])
    model = CameraModel(960, 540, k, d, distortion)
    v, u = np.mgrid[0:540:37, 0:960:53]
    rays = model.rays(u.astype(float), v.astype(float))
    pu, pv, ok = model.project(rays * 7.0)
    assert ok.all() and np.abs(pu - u.ravel()).max() < 0.05 and np.abs(pv - v.ravel()).max() < 0.05


def test_camera_hz_uses_and_decodes_only_that_many_images_per_second(tmp_path: Path) -> None:
    path = write_camera_log(tmp_path / "drive.mcap", n=12)  # one image per sweep, 10 Hz, 1.1 s

    def stamps(hz: float) -> list[int]:
        cfg = Config({**Config.default().values, "logs": {**Config.default().values["logs"], "camera_hz": hz}})
        with open_log([path], cfg) as replay:
            return [im.stamp_ns for f in replay.frames(prefetch=False) for im in f.images.values()]

    every, two = stamps(0.0), stamps(2.0)
    assert len(every) == 12
    assert two == [every[0], every[5], every[10]]  # 0, 0.5 and 1.0 s
