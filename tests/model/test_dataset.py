from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from mapcheck.errors import InputError, ModelError
from mapcheck.grid.spec import GridSpec
from mapcheck.model.augment import (
    AugmentConfig,
    augment_sample,
    crop_window,
    default_channel_groups,
    drop_channel_groups,
    rotate_about_ego,
)
from mapcheck.model.dataset import SampleDataset, ShardWriter, open_dataset, split_samples
from mapcheck.model.targets import make_targets, stopline_mask


@pytest.mark.parametrize("dtype,tol", [("uint8", 0.5 / 255 + 1e-6), ("float16", 1e-3)])
def test_shard_round_trip(tmp_path: Path, small_spec: GridSpec, dtype: str, tol: float, make_sample, channels) -> None:
    rng = np.random.default_rng(3)
    grids, masks = [], []
    with ShardWriter(tmp_path / "ds", channels, small_spec, input_dtype=dtype, shard_size=3) as w:
        for k in range(7):
            g, m = make_sample(small_spec, rng)
            grids.append(g)
            masks.append(m)
            w.add(g, m, log="L", town=f"t{k % 2}", stamp_ns=k, map_T_ego=np.eye(4))
    man = open_dataset(tmp_path / "ds")
    assert man.channels == channels and man.spec == small_spec and man.input_dtype == dtype
    assert len(man.samples) == 7 and len(list((tmp_path / "ds" / "shards").glob("*.npz"))) == 3
    assert man.samples[4].shard == "shard-00001.npz" and man.samples[4].index == 1
    assert man.samples[4].fg_fraction == pytest.approx(masks[4].mean())
    ds = SampleDataset(man)
    for k in (0, 4, 6):
        x, m = ds.load_raw(k)
        np.testing.assert_allclose(x, grids[k], atol=tol)
        np.testing.assert_array_equal(m, masks[k])
        item = ds[k]
        np.testing.assert_array_equal(item["dist"].numpy(), make_targets(masks[k])["dist"])
    assert ds[0]["x"].dtype.is_floating_point and tuple(ds[0]["dir"].shape) == (2, 64, 64)
    sub = SampleDataset(man, channels=["occupancy"])
    assert sub[0]["x"].shape[0] == 1
    with pytest.raises(ModelError, match="not in the dataset"):
        SampleDataset(man, channels=["camera"])


def test_writer_is_atomic_and_validates(tmp_path: Path, small_spec: GridSpec, channels) -> None:
    out = tmp_path / "ds"
    with pytest.raises(InputError, match="does not match"):
        with ShardWriter(out, channels, small_spec) as w:
            w.add(
                np.zeros((3, 64, 64), np.float32),
                np.zeros((64, 64)),
                log="a",
                town="t",
                stamp_ns=0,
                map_T_ego=np.eye(4),
            )
            w.add(
                np.zeros((2, 64, 64), np.float32),
                np.zeros((64, 64)),
                log="a",
                town="t",
                stamp_ns=1,
                map_T_ego=np.eye(4),
            )
    assert not out.exists() and not list(tmp_path.iterdir())
    with pytest.raises(FileNotFoundError, match="mapcheck dataset"):
        open_dataset(out)
    with ShardWriter(out, channels, small_spec) as w:
        g = np.full((3, 64, 64), 2.0, np.float32)
        g[0, 0, 0] = np.nan
        w.add(g, np.zeros((64, 64)), log="a", town="t", stamp_ns=0, map_T_ego=np.eye(4))
    info = json.loads((out / "manifest.json").read_text())["info"]
    assert info["clipped_values"] == {"intensity": 4095, "occupancy": 4096, "valid_intensity": 4096}
    assert info["nonfinite_values"] == 1


def test_signed_channels_quantized_symmetrically(tmp_path: Path, small_spec: GridSpec) -> None:
    chans = ("traffic_cos", "traffic_sin", "density")
    rng = np.random.default_rng(0)
    g = np.stack([rng.uniform(-1, 1, (64, 64)), np.zeros((64, 64)), rng.uniform(0, 1, (64, 64))]).astype(np.float32)
    g[1, 5, 5] = -0.5
    with ShardWriter(tmp_path / "ds", chans, small_spec) as w:
        w.add(g, np.zeros((64, 64)), log="a", town="t", stamp_ns=0, map_T_ego=np.eye(4))
    man = open_dataset(tmp_path / "ds")
    assert man.quant == ((127.0, 1 / 127), (127.0, 1 / 127), (0.0, 1 / 255))
    x, _ = SampleDataset(man).load_raw(0)
    np.testing.assert_allclose(x[0], g[0], atol=0.5 / 127 + 1e-6)
    assert x[1, 0, 0] == 0.0 and abs(x[1, 5, 5] + 0.5) <= 0.5 / 127 + 1e-6
    np.testing.assert_allclose(x[2], g[2], atol=0.5 / 255 + 1e-6)
    assert "clipped_values" in man.info and not man.info["clipped_values"]
    x_sel, _ = SampleDataset(man, channels=["density", "traffic_sin"]).load_raw(0)
    np.testing.assert_array_equal(x_sel, x[[2, 1]])


def test_split_by_town_never_shares_a_town(synthetic_ds: Path) -> None:
    man = open_dataset(synthetic_ds)
    train, val = split_samples(man, "town", val_fraction=0.2)
    t_towns = {man.samples[i].town for i in train}
    v_towns = {man.samples[i].town for i in val}
    assert t_towns and v_towns and not t_towns & v_towns
    assert sorted(train + val) == list(range(12))
    train, val = split_samples(man, "town", val=["alpha"])
    assert {man.samples[i].town for i in val} == {"alpha"} and len(train) == 4
    tl, vl = split_samples(man, "log", val_fraction=0.3, seed=2)
    assert not {man.samples[i].log for i in tl} & {man.samples[i].log for i in vl}
    with pytest.raises(InputError, match="not in the dataset"):
        split_samples(man, "town", val=["gamma"])
    assert man.summary(val)["samples"] == len(val)


def test_split_needs_two_towns(tmp_path: Path, small_spec: GridSpec, make_dataset) -> None:
    man = make_dataset(tmp_path / "one", small_spec, {"solo": 3})
    with pytest.raises(InputError, match="only"):
        split_samples(man, "town")


def test_rotation_keeps_mask_and_input_aligned(small_spec: GridSpec, make_sample) -> None:
    # a point 5 m straight ahead of the ego turns to 5 m left for +90 degrees (counter-clockwise from above)
    mask = stopline_mask(small_spec, [np.array([[5.0, -0.01], [5.0, 0.01]])], 0.25)
    grid = np.stack([mask.astype(np.float32), np.ones_like(mask, np.float32)])
    g2, m2 = rotate_about_ego(grid, mask, small_spec, 90.0)
    r, c = np.argwhere(m2 > 0).mean(axis=0)
    exp = small_spec.ego_to_cell(np.array([[0.0, 5.0]]))[0]
    assert abs(r + 0.5 - exp[0]) <= 1.0 and abs(c + 0.5 - exp[1]) <= 1.0
    # input channel and mask coincide after a random small rotation
    rng = np.random.default_rng(0)
    g, m = make_sample(small_spec, rng)
    g[0] = m.astype(np.float32)
    for angle in (-13.0, 7.5):
        gr, mr = rotate_about_ego(g, m, small_spec, angle)
        on = gr[0] > 0.5
        assert (on & (mr > 0)).sum() >= 0.8 * max(on.sum(), (mr > 0).sum())
        cm = np.argwhere(mr > 0).mean(axis=0)
        ci = np.argwhere(on).mean(axis=0)
        assert np.abs(cm - ci).max() < 0.5
        assert abs((mr > 0).sum() - (m > 0).sum()) <= 0.3 * (m > 0).sum()
    assert math.isclose(float(g2[1].max()), 1.0) and float(g2[1].min()) == 0.0  # rotated-in border is no data


def test_channel_dropout_zeroes_whole_group_with_validity() -> None:
    channels = ("intensity", "valid_intensity", "traffic_cos", "traffic_sin", "traffic_valid", "occupancy")
    groups = default_channel_groups(channels)
    assert groups == (("intensity", "valid_intensity"), ("traffic_cos", "traffic_sin", "traffic_valid"), ("occupancy",))
    g = np.ones((6, 4, 4), np.float32)
    out = drop_channel_groups(g, channels, groups, [False, True, False])
    assert out[2:5].sum() == 0 and out[[0, 1, 5]].min() == 1.0 and g.min() == 1.0
    spec = GridSpec(resolution_m=0.25, ahead_m=2.0, behind_m=2.0, side_m=2.0, multiple=16)
    x = np.ones((6, 16, 16), np.float32)
    cfg = AugmentConfig(rotate_prob=0.0, channel_dropout_p=0.5)
    dropped = [
        augment_sample(x, np.zeros((16, 16), np.uint8), spec, channels, cfg, np.random.default_rng(s))[0]
        for s in range(40)
    ]
    zeroed = np.array([[float(d[i].max()) == 0.0 for i in range(6)] for d in dropped])
    assert (zeroed[:, 0] == zeroed[:, 1]).all() and (zeroed[:, 2] == zeroed[:, 4]).all()
    assert 0.2 < zeroed[:, 5].mean() < 0.8


def test_augmented_dataset_is_deterministic_and_crops(synthetic_ds: Path) -> None:
    aug = AugmentConfig(rotate_prob=1.0, max_rotate_deg=10.0, channel_dropout_p=0.2)
    a = SampleDataset(synthetic_ds, augment=aug, crop_hw=(32, 32), seed=5)
    b = SampleDataset(synthetic_ds, augment=aug, crop_hw=(32, 32), seed=5)
    a.set_epoch(3)
    b.set_epoch(3)
    for k in range(3):
        assert np.array_equal(a[k]["x"].numpy(), b[k]["x"].numpy())
        assert a[k]["x"].shape == (3, 32, 32) and a[k]["mask"].shape == (32, 32)
    b.set_epoch(4)
    assert not np.array_equal(a[0]["x"].numpy(), b[0]["x"].numpy())
    m = np.zeros((64, 64), np.uint8)
    m[60, 60] = 1
    r0, c0 = crop_window(m, (32, 32), np.random.default_rng(0), fg_prob=1.0)
    assert r0 <= 60 < r0 + 32 and c0 <= 60 < c0 + 32


def test_targets_in_crop_describe_the_window(synthetic_ds: Path) -> None:
    full = SampleDataset(synthetic_ds, crop_hw=(32, 32), seed=5)
    local = SampleDataset(synthetic_ds, crop_hw=(32, 32), seed=5, targets_in_crop=True)
    for k in range(len(full)):
        a, b = full[k], local[k]
        assert np.array_equal(a["x"].numpy(), b["x"].numpy())  # the same window either way
        assert np.array_equal(a["mask"].numpy(), b["mask"].numpy())
        expect = make_targets(b["mask"].numpy(), full.targets)
        assert np.allclose(b["dir"].numpy(), expect["dir"]) and np.allclose(b["dist"].numpy(), expect["dist"])
        if not b["mask"].numpy().any():
            assert not b["dir"].numpy().any()  # no line in the window: nothing to point to


def test_rotation_turns_traffic_directions_and_fills_unknown_occupancy(small_spec: GridSpec) -> None:
    # traffic moving straight ahead (cos 1, sin 0) moves to the ego's left after +90 degrees (cos 0, sin 1)
    channels = ("occupancy", "traffic_cos", "traffic_sin", "traffic_density")
    h, w = small_spec.shape
    grid = np.zeros((4, h, w), np.float32)
    grid[0] = 0.9  # lidar saw every cell as occupied
    grid[1], grid[3] = 0.8, 0.8
    mask = np.zeros((h, w), np.uint8)
    out, _ = rotate_about_ego(grid, mask, small_spec, 90.0, channels)
    inside = out[3] > 0.79
    assert inside.any() and (~inside).any()
    assert np.allclose(out[1][inside], 0.0, atol=1e-5) and np.allclose(out[2][inside], 0.8, atol=1e-5)
    assert np.allclose(out[0][out[3] == 0], 0.5)  # rotated in from outside: unknown, not free
    out, _ = rotate_about_ego(grid, mask, small_spec, -30.0, channels)
    inside = out[3] > 0.79
    ang = np.degrees(np.arctan2(out[2][inside], out[1][inside]))
    assert np.allclose(ang, -30.0, atol=0.1)
    no_lidar = grid.copy()
    no_lidar[0] = 0.0
    out, _ = rotate_about_ego(no_lidar, mask, small_spec, 90.0, channels)
    assert float(out[0].max()) == 0.0  # a log without lidar stays all-zero (fusion's "no data")
