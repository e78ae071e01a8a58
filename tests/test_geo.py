from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mapcheck.errors import GeoError
from mapcheck.geo import SE2, SE3, MapFrame, mgrs_square_of

coord = st.floats(-10_000, 10_000, allow_nan=False)
angle = st.floats(-math.pi, math.pi, allow_nan=False)


@settings(max_examples=50, deadline=None)
@given(lat=st.floats(-60, 70), lon=st.floats(-179, 179), x=coord, y=coord)
def test_map_frame_round_trip_within_1mm(lat: float, lon: float, x: float, y: float) -> None:
    frame = MapFrame.transverse_mercator(lat, lon)
    xy = np.array([[x, y]])
    back = frame.from_wgs84(frame.to_wgs84(xy))
    assert np.abs(back - xy).max() < 1e-3


def test_map_frame_origin_is_zero_and_metric() -> None:
    frame = MapFrame.transverse_mercator(49.0, 8.4)
    assert frame.from_wgs84(np.array([[8.4, 49.0]])) == pytest.approx(np.zeros((1, 2)), abs=1e-6)
    # 1 degree of latitude is about 111.2 km
    north = frame.from_wgs84(np.array([[8.4, 49.01]]))[0]
    assert north[1] == pytest.approx(1112.0, rel=2e-3) and abs(north[0]) < 1e-6


def test_mgrs_square_matches_autoware_local_coordinates() -> None:
    frame = MapFrame.mgrs("54SVE")
    xy = frame.from_wgs84(np.array([[139.93366161080428, 35.90327302735748]]))[0]
    assert xy == pytest.approx([3774.4814, 73745.2383], abs=0.01)
    assert mgrs_square_of(35.90327302735748, 139.93366161080428) == "54SVE"
    with pytest.raises(GeoError):
        MapFrame.mgrs("99XXX")


def test_local_frame_refuses_wgs84() -> None:
    with pytest.raises(GeoError, match="--local-crs"):
        MapFrame.local().to_wgs84(np.zeros((1, 2)))


@settings(max_examples=100, deadline=None)
@given(a=st.tuples(coord, coord, angle), b=st.tuples(coord, coord, angle), p=st.tuples(coord, coord))
def test_se2_compose_inverse_apply(
    a: tuple[float, float, float], b: tuple[float, float, float], p: tuple[float, float]
) -> None:
    ta, tb = SE2(*a), SE2(*b)
    pt = np.array([p])
    assert ta.compose(tb).apply(pt) == pytest.approx(ta.apply(tb.apply(pt)), abs=1e-6)
    assert ta.inverse().apply(ta.apply(pt)) == pytest.approx(pt, abs=1e-6)
    assert np.allclose(ta.compose(tb).matrix, ta.matrix @ tb.matrix, atol=1e-6)


def test_se2_interpolate_takes_short_arc() -> None:
    a, b = SE2(0, 0, math.radians(170)), SE2(10, 0, math.radians(-170))
    mid = a.interpolate(b, 0.5)
    assert mid.x_m == pytest.approx(5.0) and abs(abs(mid.yaw_rad) - math.pi) < 1e-9


quat = st.tuples(*[st.floats(-1, 1, allow_nan=False)] * 4).filter(lambda q: sum(v * v for v in q) > 0.1)


@settings(max_examples=100, deadline=None)
@given(
    q1=quat,
    q2=quat,
    t1=st.tuples(coord, coord, coord),
    t2=st.tuples(coord, coord, coord),
    p=st.tuples(coord, coord, coord),
)
def test_se3_compose_inverse_apply(
    q1: tuple[float, ...],
    q2: tuple[float, ...],
    t1: tuple[float, float, float],
    t2: tuple[float, float, float],
    p: tuple[float, float, float],
) -> None:
    a = SE3.from_quat(t1, q1)  # type: ignore[arg-type]
    b = SE3.from_quat(t2, q2)  # type: ignore[arg-type]
    pt = np.array([p])
    assert a.compose(b).apply(pt) == pytest.approx(a.apply(b.apply(pt)), abs=1e-5)
    assert a.inverse().apply(a.apply(pt)) == pytest.approx(pt, abs=1e-5)
    back = SE3.from_quat(tuple(a.translation), a.quat_xyzw)  # type: ignore[arg-type]
    assert np.allclose(back.matrix, a.matrix, atol=1e-9)


def test_se3_interpolate_endpoints_and_middle() -> None:
    a = SE3.from_se2(SE2(0, 0, 0.0))
    b = SE3.from_se2(SE2(4, 2, math.radians(90)))
    assert np.allclose(a.interpolate(b, 0.0).matrix, a.matrix)
    assert np.allclose(a.interpolate(b, 1.0).matrix, b.matrix)
    mid = a.interpolate(b, 0.5)
    assert mid.yaw_rad == pytest.approx(math.radians(45))
    assert mid.translation == pytest.approx([2, 1, 0])


def test_se3_rejects_non_rotation() -> None:
    with pytest.raises(GeoError):
        SE3(np.diag([1.0, 2.0, 1.0]), np.zeros(3))


def test_tf_tree_static_chain() -> None:
    from mapcheck.logs.poses import TfTree

    tree = TfTree()
    tree.add("base_link", "lidar_mount", 0, SE3(), static=True)
    tree.add("lidar_mount", "lidar", 0, SE3.from_se2(SE2(1.0, 0.0, 0.5)), static=True)
    tree.add("base_link", "camera", 0, SE3(), static=False)
    assert tree.is_static_chain("base_link", "lidar")
    assert tree.is_static_chain("lidar", "base_link")
    assert not tree.is_static_chain("base_link", "camera")
    assert not tree.is_static_chain("base_link", "nowhere")
