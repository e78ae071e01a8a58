from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from mapcheck import __version__
from mapcheck.cli import main
from mapcheck.config import Config
from mapcheck.errors import ConfigError


def test_version_and_help(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--version"]) == 0
    assert __version__ in capsys.readouterr().out
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert "map" in out and "config" in out


def test_config_show_is_valid_toml_with_defaults(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["config", "show"]) == 0
    data = tomllib.loads(capsys.readouterr().out)
    assert data["grid"]["resolution_m"] == 0.26


def test_config_overlay_and_validation(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    good = tmp_path / "c.toml"
    good.write_text("[validate]\nmoved_threshold_m = 1\n")
    cfg = Config.load(good)
    assert cfg.get("validate", "moved_threshold_m") == 1.0
    assert cfg.get("grid", "resolution_m") == 0.26
    assert cfg.digest() != Config.default().digest()
    # how the replay runs (a second process or not) changes no result, so no cache is invalidated by it
    assert Config.default().merged({"logs": {"prefetch": False}}).digest() == Config.default().digest()
    bad = tmp_path / "b.toml"
    bad.write_text("[grid]\nresolution = 0.2\n")
    with pytest.raises(ConfigError, match="grid.resolution"):
        Config.load(bad)
    assert main(["config", "show", "--config", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("mapcheck: error: unknown config key grid.resolution") and err.count("\n") == 1
    typed = tmp_path / "t.toml"
    typed.write_text('[model]\nthreads = "two"\n')
    with pytest.raises(ConfigError, match="must be int"):
        Config.load(typed)
    broken = tmp_path / "x.toml"
    broken.write_text("[grid\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        Config.load(broken)


def test_unknown_command_is_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["frobnicate"]) == 2
    assert capsys.readouterr().err.startswith("mapcheck: error:")
