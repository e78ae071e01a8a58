"""Tiny seeded synthetic stop-line samples for the model tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mapcheck.geo import SE3
from mapcheck.grid.spec import GridSpec
from mapcheck.model.dataset import Manifest, ShardWriter
from mapcheck.model.targets import stopline_mask

CHANNELS = ("intensity", "occupancy", "valid_intensity")


@pytest.fixture
def small_spec() -> GridSpec:
    # 16 m x 16 m at 0.25 m: 64 x 64 cells, ego at row 48, col 32
    return GridSpec(resolution_m=0.25, ahead_m=12.0, behind_m=4.0, side_m=8.0, multiple=16)


def synthetic_sample(spec: GridSpec, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A grid whose intensity channel shows a painted stop line ahead (plus noise) and its label mask."""
    x_m = float(rng.uniform(2.0, 10.0))
    yaw = float(rng.uniform(-0.3, 0.3))
    half = float(rng.uniform(2.0, 6.0))
    d = np.array([np.sin(yaw), np.cos(yaw)]) * half
    centre = np.array([x_m, float(rng.uniform(-2.0, 2.0))])
    line = np.stack([centre - d, centre + d])
    mask = stopline_mask(spec, [line], 0.5)
    h, w = spec.shape
    intensity = 0.15 * rng.random((h, w)) + 0.8 * mask
    occupancy = np.zeros((h, w))
    r0, c0 = rng.integers(0, h - 8), rng.integers(0, w - 8)
    occupancy[r0 : r0 + 6, c0 : c0 + 6] = 1.0
    valid = np.ones((h, w))
    grid = np.stack([intensity, occupancy, valid]).astype(np.float32)
    return grid, mask


def write_synthetic_dataset(
    root: Path, spec: GridSpec, towns: dict[str, int], seed: int = 0, input_dtype: str = "uint8"
) -> Manifest:
    rng = np.random.default_rng(seed)
    with ShardWriter(root, CHANNELS, spec, input_dtype=input_dtype, shard_size=5) as w:
        for town, n in towns.items():
            for k in range(n):
                grid, mask = synthetic_sample(spec, rng)
                pose = SE3.from_quat((float(k), 2.0, 0.0), (0.0, 0.0, 0.0, 1.0))
                w.add(grid, mask, log=f"{town}-log{k % 2}", town=town, stamp_ns=1_000_000_000 * k, map_T_ego=pose)
    from mapcheck.model.dataset import open_dataset

    return open_dataset(root)


@pytest.fixture
def synthetic_ds(tmp_path: Path, small_spec: GridSpec) -> Path:
    root = tmp_path / "ds"
    write_synthetic_dataset(root, small_spec, {"alpha": 8, "beta": 4})
    return root


@pytest.fixture
def make_sample():  # type: ignore[no-untyped-def]
    return synthetic_sample


@pytest.fixture
def make_dataset():  # type: ignore[no-untyped-def]
    return write_synthetic_dataset


@pytest.fixture
def channels() -> tuple[str, ...]:
    return CHANNELS
