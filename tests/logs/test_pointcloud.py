from __future__ import annotations

import numpy as np
import pytest

from mapcheck.errors import LogError
from mapcheck.logs.msgs import typestore
from mapcheck.logs.pointcloud import decode_pointcloud2, encode_pointcloud2, estimate_intensity_scale
from mapcheck.logs.types import LidarSweep

T = typestore().types
CODES = {"i1": 1, "u1": 2, "i2": 3, "u2": 4, "i4": 5, "u4": 6, "f4": 7, "f8": 8}


def cloud(fields: list[tuple[str, str, int]], values: dict[str, np.ndarray], point_step: int, *, big: bool = False,
          height: int = 1, row_pad: int = 0) -> object:
    """A PointCloud2 with the given (name, numpy type, offset) layout, filled from ``values``."""
    n = len(next(iter(values.values())))
    order = ">" if big else "<"
    dt = np.dtype({"names": [f[0] for f in fields], "formats": [order + f[1] for f in fields],
                   "offsets": [f[2] for f in fields], "itemsize": point_step})
    rec = np.zeros(n, dt)
    for name, v in values.items():
        rec[name] = v
    width = n // height
    rows = rec.view(np.uint8).reshape(height, width * point_step)
    data = np.concatenate([rows, np.full((height, row_pad), 0xAB, np.uint8)], axis=1).reshape(-1)
    header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=12, nanosec=5), frame_id="velo")
    pf = [T["sensor_msgs/msg/PointField"](name=f[0], offset=f[2], datatype=CODES[f[1]], count=1) for f in fields]
    return T["sensor_msgs/msg/PointCloud2"](header=header, height=height, width=width, fields=pf, is_bigendian=big,
                                            point_step=point_step, row_step=width * point_step + row_pad,
                                            data=data, is_dense=False)


XYZ = np.array([[1.0, 2.0, 3.0], [-4.0, 5.5, 0.25], [7.0, -8.0, 9.0], [0.5, 0.5, -1.0]])


def test_little_endian_padded_with_ring() -> None:
    msg = cloud([("x", "f4", 0), ("y", "f4", 4), ("z", "f4", 8), ("intensity", "f4", 16), ("ring", "u2", 20)],
                {"x": XYZ[:, 0], "y": XYZ[:, 1], "z": XYZ[:, 2], "intensity": [10, 20, 30, 40], "ring": [0, 1, 2, 31]},
                point_step=32)
    s = decode_pointcloud2(msg)
    assert s.stamp_ns == 12_000_000_005 and s.frame_id == "velo"
    np.testing.assert_allclose(s.points_sensor, XYZ)
    assert s.points_sensor.dtype == np.float32 and s.intensity.dtype == np.float32
    np.testing.assert_array_equal(s.intensity, [10, 20, 30, 40])
    assert s.ring is not None and s.ring.tolist() == [0, 1, 2, 31]
    assert s.intensity_scale == 100.0


def test_big_endian_float64_xyz_and_uint8_intensity() -> None:
    msg = cloud([("x", "f8", 0), ("y", "f8", 8), ("z", "f8", 16), ("intensity", "u1", 24)],
                {"x": XYZ[:, 0], "y": XYZ[:, 1], "z": XYZ[:, 2], "intensity": [1, 2, 250, 255]},
                point_step=25, big=True)
    s = decode_pointcloud2(msg)
    np.testing.assert_allclose(s.points_sensor, XYZ)
    np.testing.assert_array_equal(s.intensity, [1, 2, 250, 255])
    assert s.intensity_scale == 255.0
    assert s.ring is None


def test_missing_intensity_gives_zeros_and_integer_xyz() -> None:
    msg = cloud([("z", "i2", 4), ("x", "i2", 0), ("y", "i2", 2), ("t", "f8", 8)],
                {"x": [1, 2], "y": [3, 4], "z": [5, -6], "t": [0.1, 0.2]}, point_step=16)
    s = decode_pointcloud2(msg)
    np.testing.assert_array_equal(s.points_sensor, [[1, 3, 5], [2, 4, -6]])
    np.testing.assert_array_equal(s.intensity, [0, 0])


def test_organized_with_nan_inf_and_row_padding() -> None:
    xyz = np.arange(24, dtype=np.float64).reshape(8, 3)
    xyz[1] = np.nan
    xyz[5, 2] = np.inf
    xyz[6, 0] = -np.inf
    msg = cloud([("x", "f4", 0), ("y", "f4", 4), ("z", "f4", 8), ("intensity", "f4", 12)],
                {"x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2], "intensity": np.arange(8) / 10}, point_step=16,
                height=2, row_pad=12)
    s = decode_pointcloud2(msg)
    keep = [0, 2, 3, 4, 7]
    np.testing.assert_allclose(s.points_sensor, xyz[keep])
    np.testing.assert_allclose(s.intensity, np.arange(8)[keep] / 10, rtol=1e-6)
    assert s.intensity_scale == 1.0


def test_empty_cloud_and_all_nan() -> None:
    empty = cloud([("x", "f4", 0), ("y", "f4", 4), ("z", "f4", 8)], {"x": [], "y": [], "z": []}, point_step=12)
    assert decode_pointcloud2(empty).n_points == 0
    nan = cloud([("x", "f4", 0), ("y", "f4", 4), ("z", "f4", 8)], {"x": [np.nan], "y": [0], "z": [0]}, point_step=12)
    assert decode_pointcloud2(nan).n_points == 0


def test_bad_layouts_are_log_errors() -> None:
    noz = cloud([("x", "f4", 0), ("y", "f4", 4)], {"x": [1.0], "y": [2.0]}, point_step=8)
    with pytest.raises(LogError, match="no z field"):
        decode_pointcloud2(noz)
    short = cloud([("x", "f4", 0), ("y", "f4", 4), ("z", "f4", 8)], {"x": [1.0, 2], "y": [2.0, 3], "z": [0, 0]},
                  point_step=12)
    short.data = short.data[:-5]  # type: ignore[attr-defined]
    with pytest.raises(LogError, match="truncated"):
        decode_pointcloud2(short)
    outside = cloud([("x", "f4", 0), ("y", "f4", 4), ("z", "f4", 8)], {"x": [1.0], "y": [2.0], "z": [0]},
                    point_step=12)
    outside.fields[2].offset = 10  # type: ignore[attr-defined]
    with pytest.raises(LogError, match="outside point_step"):
        decode_pointcloud2(outside)


def test_encode_decode_round_trip() -> None:
    rng = np.random.default_rng(3)
    pts = rng.normal(size=(500, 3)).astype(np.float32)
    s = LidarSweep(5, "lidar", pts, rng.uniform(0, 1, 500).astype(np.float32), np.arange(500) % 64)
    header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=5), frame_id="lidar")
    msg = encode_pointcloud2(s, typestore(), header)
    raw = typestore().serialize_cdr(msg, "sensor_msgs/msg/PointCloud2")
    back = decode_pointcloud2(typestore().deserialize_cdr(raw, "sensor_msgs/msg/PointCloud2"))
    np.testing.assert_array_equal(back.points_sensor, pts)
    np.testing.assert_array_equal(back.intensity, s.intensity)
    assert back.ring is not None and np.array_equal(back.ring, s.ring)
    no_ring = encode_pointcloud2(LidarSweep(5, "lidar", pts, s.intensity), typestore(), header)
    assert [f.name for f in no_ring.fields] == ["x", "y", "z", "intensity"]


def test_intensity_scale_estimate() -> None:
    assert estimate_intensity_scale(np.array([0.1, 1.9], np.float32)) == 2.0
    assert estimate_intensity_scale(np.array([3.0, 200.0], np.float32)) == 255.0
    assert estimate_intensity_scale(np.array([3.0, 3000.0], np.float32)) == 4095.0
    assert estimate_intensity_scale(np.zeros(0, np.float32)) == 1.0
