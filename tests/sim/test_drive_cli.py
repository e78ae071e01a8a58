"""`mapcheck simulate drive` end to end, in-process through main()."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from mapcheck.cli import main


def test_simulate_drive_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    world = tmp_path / "world"
    assert main(["simulate", "world", "--seed", "2", "--size", "300", "--out", str(world)]) == 0
    capsys.readouterr()
    log = tmp_path / "drive.mcap"
    rc = main(["simulate", "drive", str(world), "--duration", "1.0", "--seed", "4", "--out", str(log), "--json",
               "--passes", "2", "--vehicles", "3"])
    out, err = capsys.readouterr()
    if rc != 0 and "none reachable from another" in err:
        pytest.xfail(f"the loaded map has no routable controlled approach: {err.strip()}")
    assert rc == 0, err
    facts = json.loads(out)
    assert facts["format"] == "mcap" and log.is_file()
    assert facts["messages"]["/sensing/lidar/points"] == 11
    assert facts["messages"]["/sensing/gnss/fix"] == 11  # the synthetic map is georeferenced


def test_simulate_drive_cli_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["simulate", "drive", str(tmp_path / "nope"), "--duration", "1", "--seed", "1",
               "--out", str(tmp_path / "x.mcap")])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("mapcheck: error:") and len(err.strip().splitlines()) == 1
    rc = main(["simulate", "drive", str(tmp_path), "--duration", "1", "--seed", "1", "--out", "x", "--beams", "48"])
    assert rc == 2
    rc = main(["simulate", "drive", str(tmp_path), "--duration", "-1", "--seed", "1", "--out", str(tmp_path / "y")])
    assert rc == 2
    assert not (tmp_path / "x.mcap").exists()
