"""One rule for the grid geometry: the checkpoint's where one is used, else the config's [grid]."""

from __future__ import annotations

import pytest

from mapcheck.config import Config
from mapcheck.errors import ConfigError
from mapcheck.grid.spec import GridSpec, grid_spec_for


def test_without_a_checkpoint_the_config_geometry_is_the_grid() -> None:
    cfg = Config.default().merged({"grid": {"ahead_m": 41.6}})
    spec = grid_spec_for(cfg)
    assert spec.ahead_m == 41.6 and spec != GridSpec()
    assert grid_spec_for(None) == GridSpec()


def test_with_a_checkpoint_its_grid_wins_over_default_config_values() -> None:
    ckpt = GridSpec(ahead_m=41.6)
    assert grid_spec_for(Config.default(), ckpt) == ckpt  # defaults are not a user's choice


def test_a_config_geometry_the_checkpoint_does_not_share_is_an_error() -> None:
    cfg = Config.default().merged({"grid": {"ahead_m": 41.6}}, "night.toml")
    with pytest.raises(ConfigError, match=r"ahead_m = 41.6 \(checkpoint: 58.24\).*differs") as exc:
        grid_spec_for(cfg, GridSpec())
    assert exc.value.where == "night.toml"


def test_a_config_that_repeats_the_checkpoint_geometry_is_fine() -> None:
    cfg = Config.default().merged({"grid": {"resolution_m": 0.26, "traffic_decay_s": 5.0}})
    assert grid_spec_for(cfg, GridSpec()) == GridSpec()
