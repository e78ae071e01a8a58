"""World accumulator: crop rotation, rolling re-centring, bounded memory; WorldGrid conversions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mapcheck.geo import SE2, SE3
from mapcheck.grid.accumulator import WorldLayers
from mapcheck.grid.fusion import Fuser
from mapcheck.grid.spec import GridSpec, WorldGrid
from mapcheck.logs.types import GroundLayer
from tests.grid.synthetic import Box, Paint, make_frame

NS = 1_000_000_000


def test_world_grid_round_trip_and_covering():
    spec = GridSpec()
    wg = WorldGrid.covering(spec, recentre_m=8.0)
    assert wg.size % 32 == 0
    reach = math.hypot((spec.ahead_m + spec.behind_m) / 2, spec.side_m) + 8.0
    assert wg.size * wg.resolution_m / 2 >= reach
    np.testing.assert_allclose(spec.crop_center_ego, [(spec.ahead_m - spec.behind_m) / 2, 0.0])
    g = wg.centred_on(np.array([1234.5, -987.6]))
    assert g.offset_m(np.array([1234.5, -987.6])) <= g.resolution_m
    xy = np.array([[1230.0, -990.0], [1250.3, -970.1]])
    np.testing.assert_allclose(g.cell_to_map(g.map_to_cell(xy)), xy, atol=1e-9)
    loc = (xy - g.corner_m).astype(np.float32)
    rows, cols, inside = g.local_to_index(loc[:, 0], loc[:, 1])
    rc = np.floor(g.map_to_cell(xy)).astype(int)
    assert inside.all() and (rows == rc[:, 0]).all() and (cols == rc[:, 1]).all()


@pytest.mark.parametrize("yaw_deg", [0.0, 30.0, 90.0, 180.0, -135.0, 77.7])
def test_crop_puts_map_feature_where_gridspec_says(yaw_deg):
    spec = GridSpec()
    world = WorldLayers(WorldGrid.covering(spec, 8.0), {"a": (0.0, np.float32)}, 8.0)
    ego = SE2(503.3, -211.9, math.radians(yaw_deg))
    world.reset(np.array([ego.x_m + 3.0, ego.y_m - 2.0]))  # ego a little off the accumulator centre
    feature_map = np.array([[ego.x_m + 14.0, ego.y_m + 9.0], [ego.x_m - 11.0, ego.y_m + 4.0]])
    rc = np.floor(world.grid.map_to_cell(feature_map)).astype(int)
    world.layers["a"][rc[:, 0], rc[:, 1]] = 1.0
    out = world.crop("a", spec, world.crop_matrix(spec, ego))  # bilinear
    # Where GridSpec says the feature's world-cell centre lies in the ego frame.
    centres = world.grid.cell_to_map(rc + 0.5)
    r, c, inside = spec.ego_to_index(ego.inverse().apply(centres))
    assert inside.all()
    for k in range(2):
        win = out[r[k] - 4 : r[k] + 5, c[k] - 4 : c[k] + 5]
        pr, pc = np.unravel_index(np.argmax(win), win.shape)
        assert win.max() > 0.2 and abs(pr - 4) <= 1 and abs(pc - 4) <= 1, (yaw_deg, k, pr, pc)
        # Mass is preserved (one source cell of the same size): the neighbourhood sums to ~1.
        assert abs(win.sum() - 1.0) < 0.35
    assert abs(out.sum() - 2.0) < 0.7


@pytest.mark.parametrize("yaw_deg", [0.0, 45.0, 90.0, 200.0])
def test_lidar_box_lands_at_its_ego_position(yaw_deg):
    ego = SE2(40.0, 25.0, math.radians(yaw_deg))
    box_map = ego.apply(np.array([[18.0, -6.0]]))[0]
    box = Box(float(box_map[0]), float(box_map[1]), ego.yaw_rad, 2.0, 2.0, 0.0, 1.5)
    f = Fuser()
    for i in range(3):
        f.update(make_frame(i * NS // 10, ego, [box], n_azimuth=1800))
    g = f.snapshot()
    occ = g.channel("occupancy")
    r, c, _ = g.spec.ego_to_index(np.array([[17.0, -6.0], [17.0, -5.5], [17.0, -6.5]]))  # front face x = 17
    for k in range(3):  # within one cell of the face (bilinear resampling spreads a one-cell face)
        assert occ[r[k] - 1 : r[k] + 2, c[k] - 1 : c[k] + 2].max() > 0.75, (yaw_deg, k)
    r, c, _ = g.spec.ego_to_index(np.array([[15.5, -6.0], [12.0, -6.0], [17.0, -3.0]]))
    assert (occ[r, c] < 0.4).all(), (yaw_deg, occ[r, c])
    np.testing.assert_allclose(g.map_T_ego.matrix, SE3.from_se2(ego).matrix, atol=1e-9)


def test_rolling_memory_bounded_and_content_kept():
    f = Fuser()
    mark = Paint(30.0, 0.0, 0.0, 4.0, 6.0)
    n0 = f.world.nbytes
    frames = 0
    for i in range(400):  # 2 km straight drive at 5 m per frame, sparse sweeps
        x = 5.0 * i
        paint = [mark] if x < 60 else []
        f.update(make_frame(i * NS // 10, SE2(x, 0.0, 0.0), [], paint, n_beams=8, fov_deg=(-20.0, -2.0),
                            n_azimuth=256))
        frames += 1
        if x == 20.0:  # the painted line 10 m ahead is in the grid
            g = f.snapshot()
            r, c, _ = g.spec.ego_to_index(np.array([[10.0, 0.0]]))
            before = g.channel("intensity")[r[0] - 6 : r[0] + 7, c[0] - 4 : c[0] + 5].max()
        if x == 40.0:  # after at least one re-centring, still in the right place (10 m behind)
            g = f.snapshot()
            assert f.world.n_shifts >= 2
            r, c, _ = g.spec.ego_to_index(np.array([[-10.0, 0.0]]))
            after = g.channel("intensity")[r[0] - 6 : r[0] + 7, c[0] - 4 : c[0] + 5].max()
    assert before > 0.8 and after > 0.8
    one_layer = f.world.grid.size**2 * 4
    assert f.world.nbytes == n0 + one_layer  # the layers plus one reusable shift buffer, however far we drove
    assert f.world.n_shifts > 100
    anchor = 5.0 * 399 + f.spec.crop_center_ego[0]  # the accumulator follows the grid centre, ahead of the ego
    assert abs(f.world.grid.center_m[0] - anchor) <= f.world.recentre_m + 0.26


def test_pose_jump_resets_accumulator():
    f = Fuser()
    f.update(make_frame(0, SE2(), [Box(15.0, 0.0, 0.0, 2.0, 2.0, 0.0, 1.5)], n_azimuth=512))
    f.update(make_frame(NS // 10, SE2(500.0, 0.0, 0.0), [], n_beams=4, fov_deg=(30.0, 40.0), n_azimuth=16))
    g = f.snapshot()
    np.testing.assert_allclose(g.channel("occupancy"), 0.5)


def _layer(name, values, frame_id, frame_T_grid, res=0.2, stamp=0):
    return GroundLayer(stamp, frame_id, name, res, frame_T_grid, np.asarray(values, np.float32))


def test_camera_layers_map_and_base_frame():
    # A 10 x 10 m markings layer in the map frame, paint likelihood 0.9 on a 1 m band at map x 20..21.
    vals = np.full((50, 50), 0.1, np.float32)
    vals[:, 25:30] = 0.9  # columns = grid x: x in [5.0, 6.0) m from the layer origin
    vals[:5, :] = np.nan  # not seen
    sem = np.ones((50, 50), np.float32)
    sem[:, :10] = 2  # sidewalk for grid x < 2 m
    sem[:, 10:15] = 3  # grass
    sem[40:, :] = np.nan
    origin = SE3.from_se2(SE2(15.0, -5.0, 0.0))
    ground = {"markings": _layer("markings", vals, "map", origin), "semantics": _layer("semantics", sem, "map", origin)}
    ego = SE2(0.0, 0.0, math.radians(10.0))
    f = Fuser()
    f.update(make_frame(0, ego, [], ground=ground, n_beams=4, n_azimuth=64))
    g = f.snapshot()
    assert g.valid["camera"]

    def at(name, xy_map):
        r, c, inside = g.spec.ego_to_index(ego.inverse().apply(np.asarray(xy_map, float)))
        assert inside.all()
        return g.channel(name)[r, c]

    np.testing.assert_allclose(at("markings", [[20.5, 0.0], [20.5, 3.0]]), 0.9, atol=1e-5)
    np.testing.assert_allclose(at("markings", [[18.0, 0.0], [23.0, 2.0]]), 0.1, atol=1e-5)
    np.testing.assert_allclose(at("markings", [[20.5, -4.6], [40.0, 0.0], [5.0, 0.0]]), 0.0)  # unseen / outside
    np.testing.assert_allclose(at("semantics_sidewalk", [[16.0, 0.0]]), 1.0)
    np.testing.assert_allclose(at("semantics_grass", [[17.5, 0.0]]), 1.0)
    np.testing.assert_allclose(at("semantics_road", [[22.0, 0.0], [17.5, 0.0]]), [1.0, 0.0])
    np.testing.assert_allclose(at("semantics_road", [[22.0, 4.5]]), 0.0)  # NaN rows: unseen
    # The same layer given in the base frame lands in the same map place.
    base_T_grid = SE3.from_se2(ego).inverse().compose(origin)
    ground_b = {"markings": _layer("markings", vals, "base_link", base_T_grid)}
    f2 = Fuser()
    f2.update(make_frame(0, ego, [], ground=ground_b, n_beams=4, n_azimuth=64))
    np.testing.assert_allclose(f2.snapshot().channel("markings"), g.channel("markings"), atol=1e-5)


def test_validity_flags_zero_fill():
    f = Fuser()
    tr = None
    f.update(make_frame(0, SE2(), [], tracks=tr, n_beams=4, fov_deg=(30.0, 40.0), n_azimuth=16))  # sky only
    g = f.snapshot()
    assert g.valid == {"lidar": False, "camera": False, "tracks": False}
    assert not g.grid.any()


def test_camera_layers_running_mean():
    origin = SE3.from_se2(SE2(10.0, -5.0, 0.0))
    f = Fuser()
    for i, (mark, cls) in enumerate([(0.2, 1.0), (0.6, 1.0), (1.0, 3.0), (0.2, 1.0), (0.0, np.nan)]):
        ground = {
            "markings": _layer("markings", np.full((50, 50), mark), "map", origin, stamp=i),
            "semantics": _layer("semantics", np.full((50, 50), cls), "map", origin, stamp=i),
        }
        f.update(make_frame(i * NS // 10, SE2(), [], ground=ground, n_beams=4, n_azimuth=64))
        if i == 3:  # the same stamp again is not a new observation
            f.update(make_frame(i * NS // 10 + 1, SE2(), [], ground=ground, n_beams=4, n_azimuth=64))
    g = f.snapshot()
    r, c, _ = g.spec.ego_to_index(np.array([[15.0, 0.0]]))
    np.testing.assert_allclose(g.channel("markings")[r, c], (0.2 + 0.6 + 1.0 + 0.2 + 0.0) / 5, atol=1e-5)
    np.testing.assert_allclose(g.channel("semantics_road")[r, c], 0.75, atol=1e-5)  # NaN: no observation
    np.testing.assert_allclose(g.channel("semantics_grass")[r, c], 0.25, atol=1e-5)
    np.testing.assert_allclose(g.channel("semantics_sidewalk")[r, c], 0.0, atol=1e-6)


@pytest.mark.parametrize(
    ("spec", "ego"),
    [
        (GridSpec(), SE2(654321.7, 5312345.2, 2.0)),  # UTM-sized map coordinates stay exact (float32 locally)
        (GridSpec(0.26, 33.28, 8.32, 16.64), SE2(-20.0, 5.0, -0.7)),  # a smaller grid: 160 x 128 cells
    ],
)
def test_large_coordinates_and_other_gridspec(spec, ego):
    box_map = ego.apply(np.array([[12.0, 3.0]]))[0]
    box = Box(float(box_map[0]), float(box_map[1]), ego.yaw_rad, 2.0, 2.0, 0.0, 1.5)
    f = Fuser(spec)
    for i in range(2):
        f.update(make_frame(i * NS // 10, ego, [box], n_azimuth=1800))
    g = f.snapshot()
    assert g.grid.shape[1:] == spec.shape
    occ = g.channel("occupancy")
    r, c, _ = spec.ego_to_index(np.array([[11.0, 3.0], [7.0, 3.0]]))  # front face x = 11; free before it
    assert occ[r[0] - 1 : r[0] + 2, c[0] - 1 : c[0] + 2].max() > 0.7
    assert occ[r[1], c[1]] < 0.4


def test_crop_always_inside_accumulator_while_following():
    rng = np.random.default_rng(3)
    f = Fuser()
    spec = f.spec
    corners_rc = np.array([[0.0, 0.0], [0.0, spec.width], [spec.height, 0.0], [spec.height, spec.width]])
    x = y = yaw = 0.0
    for i in range(300):  # a random wiggly drive with U-turns
        yaw += float(rng.normal(0.0, 0.4))
        step = float(rng.uniform(0.0, 3.0))
        x, y = x + step * math.cos(yaw), y + step * math.sin(yaw)
        pose = SE3.from_se2(SE2(x, y, yaw))
        anchor = f.anchor_m(pose)
        if i == 0:
            f.world.reset(anchor)
        else:
            f.world.follow(anchor)
        corners_map = SE2(x, y, yaw).apply(spec.cell_to_ego(corners_rc))
        rc = f.world.grid.map_to_cell(corners_map)
        assert (rc >= 0).all() and (rc <= f.world.grid.size).all(), (i, rc)


@pytest.mark.parametrize("direction", [(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (-0.7, -0.7), (0.6, -0.8)])
def test_shift_keeps_map_cells_in_place(direction):
    world = WorldLayers(WorldGrid(0.26, 128), {"a": (0.0, np.float32), "b": (0.0, np.float32)}, 1.0)
    world.reset(np.zeros(2))
    pts = np.array([[1.37, -2.11], [-3.03, 4.41], [0.11, 0.07]])  # off cell boundaries
    rc = np.floor(world.grid.map_to_cell(pts)).astype(int)
    world.layers["a"][rc[:, 0], rc[:, 1]] = [1.0, 2.0, 3.0]
    world.layers["b"][rc[:, 0], rc[:, 1]] = [4.0, 5.0, 6.0]
    for step in range(1, 4):  # three shifts of ~3 m each: the points stay inside the 33 m grid
        assert world.follow(np.array(direction) * 3.0 * step)
        rc = np.floor(world.grid.map_to_cell(pts)).astype(int)
        assert world.layers["a"][rc[:, 0], rc[:, 1]].tolist() == [1.0, 2.0, 3.0]
        assert world.layers["b"][rc[:, 0], rc[:, 1]].tolist() == [4.0, 5.0, 6.0]
        assert world.layers["a"].sum() == 6.0 and world.layers["b"].sum() == 15.0
