"""Config values out of their range are one-line ConfigErrors on load; keys without effect stay out of the digest."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from mapcheck.cli import main
from mapcheck.config import BOUNDS, DEFAULTS, NO_OUTPUT_EFFECT, Config
from mapcheck.errors import ConfigError
from mapcheck.logs.roles import PRESET_NAMES

BAD: list[tuple[str, str, Any]] = [
    ("grid", "resolution_m", 0.0),
    ("grid", "resolution_m", -0.26),
    ("grid", "resolution_m", float("nan")),
    ("grid", "resolution_m", float("inf")),
    ("grid", "ahead_m", 0.0),
    ("grid", "behind_m", -1.0),
    ("grid", "side_m", float("inf")),
    ("grid", "traffic_decay_s", 0.0),
    ("grid", "occupancy_hit_logodds", -0.5),
    ("grid", "occupancy_hit_logodds", 0.0),
    ("grid", "occupancy_miss_logodds", 0.4),
    ("grid", "occupancy_miss_logodds", float("-inf")),
    ("validate", "inference_hz", 0.0),
    ("validate", "inference_hz", -1.0),
    ("validate", "inference_hz", 2e9),
    ("validate", "max_range_m", 0.0),
    ("validate", "moved_threshold_m", -0.5),
    ("model", "threshold", 1.0),
    ("model", "threshold", -0.1),
    ("model", "threads", 0),
    ("lines", "merge_dist_m", -0.3),
    ("lines", "merge_angle_deg", 120.0),
    ("lines", "merge_max_gap_m", float("nan")),
    ("lines", "min_length_m", -1.0),
    ("logs", "max_gap_s", 0.0),
    ("logs", "lookahead_s", -1.0),
    ("logs", "max_pose_jump_m", 0.0),
    ("logs", "preset", "ros"),
    ("associate", "angle_thresh_deg", 0.0),
    ("associate", "search_margin_m", -6.0),
    ("map", "intersection_merge_m", -1.0),
]


def _toml_value(v: Any) -> str:
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, float) and v != v:
        return "nan"
    if isinstance(v, float) and v in (float("inf"), float("-inf")):
        return "inf" if v > 0 else "-inf"
    return repr(v)


def _one_error_line(err: str) -> str:
    assert err.startswith("mapcheck: error: ") and err.count("\n") == 1, err
    assert "Traceback" not in err
    return err


@pytest.mark.parametrize(("section", "key", "value"), BAD)
def test_out_of_range_value_is_one_line_naming_key_value_range_and_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], section: str, key: str, value: Any
) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(f"[{section}]\n{key} = {_toml_value(value)}\n")
    with pytest.raises(ConfigError):
        Config.load(p)
    with pytest.raises(ConfigError):
        Config.default().merged({section: {key: value}})
    assert main(["config", "show", "--config", str(p)]) == 2
    err = _one_error_line(capsys.readouterr().err)
    assert f"{section}.{key}" in err and str(p) in err
    assert BOUNDS[(section, key)].text() in err
    assert repr(value) in err


def test_every_number_has_a_bound_and_the_defaults_are_in_range() -> None:
    keys = {(s, k) for s, kv in DEFAULTS.items() for k in kv}
    numeric = {(s, k) for s, k in keys if type(DEFAULTS[s][k]) in (int, float)}
    assert numeric <= set(BOUNDS) <= keys
    Config.default().merged({s: dict(kv) for s, kv in DEFAULTS.items()})  # the defaults pass their own bounds
    assert BOUNDS[("logs", "preset")].choices == PRESET_NAMES


@pytest.mark.parametrize(
    ("section", "key", "value"),
    [
        ("model", "threshold", 0.0),  # 0 = the checkpoint's threshold
        ("model", "threshold", 0.99),
        ("logs", "lookahead_s", 0.0),
        ("lines", "merge_dist_m", 0.0),
        ("map", "intersection_merge_m", 0.0),
        ("validate", "inference_hz", 20),
        ("logs", "preset", "autoware"),
    ],
)
def test_edge_values_in_range_load(section: str, key: str, value: Any) -> None:
    assert Config.default().merged({section: {key: value}}).get(section, key) == value


def test_huge_grid_is_refused_with_its_size(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = tmp_path / "huge.toml"
    p.write_text("[grid]\nresolution_m = 0.001\n")  # 83.2 m x 66.56 m at 1 mm: 5.5e9 cells
    with pytest.raises(ConfigError, match="GiB"):
        Config.load(p)
    assert main(["config", "show", "--config", str(p)]) == 2
    err = _one_error_line(capsys.readouterr().err)
    assert "grid" in err and "GiB" in err and str(p) in err
    # the limit is about 2**26 cells: a 4x finer grid than the default (1.3M cells) still loads
    Config.default().merged({"grid": {"resolution_m": 0.065}})
    with pytest.raises(ConfigError, match="cells"):
        Config.default().merged({"grid": {"side_m": 100000.0}})


def test_keys_without_effect_on_results_stay_out_of_the_digest() -> None:
    base = Config.default()
    assert {("model", "threads"), ("map", "tolerant")} <= NO_OUTPUT_EFFECT
    quiet = base.merged({"model": {"threads": 7}, "map": {"tolerant": True}, "logs": {"prefetch": False},
                         "validate": {"overlap_inference": False}})
    assert quiet.digest() == base.digest()
    assert base.merged({"grid": {"traffic_decay_s": 10.0}}).digest() != base.digest()
    assert base.merged({"model": {"threshold": 0.4}}).digest() != base.digest()
    assert base.merged({"validate": {"inference_hz": 2.0}}).digest() != base.digest()
