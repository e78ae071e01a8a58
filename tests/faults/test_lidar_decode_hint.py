"""Fault 2: an undecodable PointCloud2 is named by validate's error and reported by ``check`` (inspect)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from mapcheck.cli import main
from mapcheck.config import Config
from mapcheck.errors import LogError
from mapcheck.logs import writer as writer_mod
from mapcheck.logs.replay import open_log
from mapcheck.validate.inputs import LogInput
from mapcheck.validate.process import ReplayStats, iter_predictions
from tests.faults.test_clock_reset import _Zeros
from tests.logs.helpers import write_log

N = 12


def _no_z_log(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    encode = writer_mod.encode_pointcloud2

    def without_z(sweep: Any, store: Any, header: Any) -> Any:
        msg = encode(sweep, store, header)
        msg.fields = [f for f in msg.fields if f.name != "z"]
        return msg

    monkeypatch.setattr(writer_mod, "encode_pointcloud2", without_z)
    path = write_log(tmp_path / "noz.mcap", n=N)
    monkeypatch.undo()
    return path


def test_check_reports_sweeps_unusable_with_reason(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = _no_z_log(tmp_path, monkeypatch)
    with open_log(path) as r:
        checks = r.check()
        errors = [i for i in r.issues if i.kind == "decode_error"]
    assert checks["frames"] == 0 and checks["skipped"] == N
    assert len(errors) == N and all("no z field" in i.message for i in errors)


def test_validate_error_names_the_decode_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = _no_z_log(tmp_path, monkeypatch)
    cfg = Config.default().merged({"logs": {"prefetch": False}})
    with pytest.raises(LogError) as err:
        list(iter_predictions(LogInput((path,)), _Zeros(), cfg, ReplayStats()))
    msg = str(err.value)
    assert "no usable lidar sweeps" in msg
    assert f"{N} sweeps failed to decode (PointCloud2 has no z field" in msg
    assert "\n" not in msg


def test_inspect_text_says_skipped(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    path = _no_z_log(tmp_path, monkeypatch)
    assert main(["inspect", str(path)]) == 0
    out = capsys.readouterr().out
    assert f"0 usable, {N} skipped" in out and "no z field" in out
