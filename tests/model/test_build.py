"""`mapcheck dataset` on synthetic fused frames (replay faked, fusion real): labels land on the paint."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mapcheck.cli import main
from mapcheck.geo import SE2, MapFrame
from mapcheck.model.build import frame_mask, town_of
from mapcheck.model.dataset import SampleDataset, open_dataset
from tests.grid.synthetic import Paint, make_frame

NS = 1_000_000_000
T0 = 1_700_000_000 * NS


class FakeReplay:
    def __init__(self, frames: list[Any]) -> None:
        self._frames = frames

    def frames(self, start_ns: int | None = None, end_ns: int | None = None) -> Any:
        return iter(self._frames)

    def __enter__(self) -> FakeReplay:
        return self

    def __exit__(self, *exc: object) -> None:
        return None


@pytest.fixture
def town(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    frame = MapFrame.transverse_mercator(48.0, 11.0)
    line = np.array([[15.0, -3.5], [15.0, 3.5]])
    lonlat = frame.to_wgs84(line)
    doc = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "properties": {"id": 7, "width": "0.6"},
                "geometry": {"type": "LineString", "coordinates": lonlat.tolist()},
            }
        ],
    }
    d = tmp_path / "townA"
    d.mkdir()
    (d / "map.geojson").write_text(json.dumps(doc))
    (tmp_path / "cfg.toml").write_text('[map]\norigin = "48.0,11.0"\n')
    frames = [
        make_frame(
            T0 + i * NS // 10, SE2(0.25 * i, 0.0, 0.0), [], [Paint(15.0, 0.0, 0.0, 0.6, 7.0)], n_beams=32, n_azimuth=720
        )
        for i in range(8)
    ]
    import mapcheck.logs.replay as replay_mod

    monkeypatch.setattr(replay_mod, "open_log", lambda path, cfg=None, map_frame=None: FakeReplay(frames))
    for name in ("a.mcap", "b.mcap"):
        (tmp_path / name).write_bytes(b"")
    return tmp_path


def test_dataset_command_labels_align_with_paint(town: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = town / "ds"
    rc = main(
        [
            "dataset",
            str(town / "a.mcap"),
            str(town / "b.mcap"),
            "--map",
            str(town / "townA" / "map.geojson"),
            "--out",
            str(out),
            "--every-n",
            "4",
            "--config",
            str(town / "cfg.toml"),
        ]
    )
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    man = open_dataset(out)
    assert len(man.samples) == 4 and man.groups("town") == ["townA"] and man.groups("log") == ["a.mcap", "b.mcap"]
    assert "lidar" in man.info["channel_groups"]
    x, mask = SampleDataset(man).load_raw(1)
    rows = np.nonzero(mask.any(axis=1))[0]
    ego_x = 0.25 * 7  # 8th frame
    exp_row = (man.spec.ahead_m - (15.0 - ego_x)) / man.spec.resolution_m
    assert abs(rows.mean() - exp_row) <= 1.5 and 1 <= len(rows) <= 4  # 0.6 m wide: 2-3 rows
    inten = x[man.channels.index("intensity")]
    assert inten[mask > 0].mean() > 3 * inten[(mask == 0) & (inten > 0)].mean()
    rc = main(
        [
            "train",
            str(out),
            "--out",
            str(town / "ck"),
            "--model",
            "tiny",
            "--epochs",
            "1",
            "--quiet",
            "--config",
            str(_train_cfg(town)),
        ]
    )
    assert rc == 0, capsys.readouterr().err


def _train_cfg(town: Path) -> Path:
    p = town / "train.toml"
    p.write_text('[train]\nsplit_by = "log"\ncrop_hw = [64, 64]\nbatch_size = 2\nthreads = 1\n')
    return p


def test_append_and_errors(town: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = town / "ds"
    args = [
        "--map",
        str(town / "townA" / "map.geojson"),
        "--out",
        str(out),
        "--config",
        str(town / "cfg.toml"),
        "--quiet",
        "--every-n",
        "8",
    ]
    assert main(["dataset", str(town / "a.mcap"), *args]) == 0
    assert main(["dataset", str(town / "b.mcap"), *args, "--append", "--town", "townB"]) == 0
    man = open_dataset(out)
    assert man.groups("town") == ["townA", "townB"]
    assert main(["dataset", str(town / "a.mcap"), *args, "--every-n", "0"]) == 2
    assert "--every-n" in capsys.readouterr().err
    assert len(open_dataset(out).samples) == 2  # failed run left the dataset as it was


def test_town_names_and_mask_far_lines(town: Path) -> None:
    assert town_of("/x/town7/map.osm") == "town7" and town_of("/x/berlin.osm") == "berlin"
    from mapcheck.geo import SE3
    from mapcheck.grid.spec import GridSpec

    class F:
        spec = GridSpec()
        map_T_ego = SE3.from_se2(SE2(1000.0, 0.0, 0.0))

    assert not frame_mask(F(), [np.array([[15.0, -3.5], [15.0, 3.5]])], [0.3]).any()


def test_explain_command(town: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    import cv2
    import torch

    from mapcheck.config import Config
    from mapcheck.grid import at_time
    from mapcheck.grid.fusion import CHANNELS, spec_from_config
    from mapcheck.model.checkpoint import save_checkpoint
    from mapcheck.model.unet import build_model

    frames = [
        make_frame(
            T0 + i * NS // 10, SE2(0.25 * i, 0.0, 0.0), [], [Paint(15.0, 0.0, 0.0, 0.6, 7.0)], n_beams=32, n_azimuth=720
        )
        for i in range(4)
    ]
    monkeypatch.setattr(at_time, "open_replay", lambda paths, config, map_frame=None: FakeReplay(frames))
    torch.manual_seed(0)
    spec = spec_from_config(Config.default())
    save_checkpoint(town / "ck", build_model(len(CHANNELS), "tiny").eval(), channels=CHANNELS, spec=spec)
    png = town / "ex.png"
    rc = main(["explain", str(town / "a.mcap"), "--time", "0.3", "--out", str(png), "--model", str(town / "ck")])
    assert rc == 0, capsys.readouterr().err
    img = cv2.imread(str(png))
    assert img is not None and img.shape[1] == 5 * spec.width
    save_checkpoint(town / "bad", build_model(3, "tiny").eval(), channels=("a", "b", "c"), spec=spec)
    rc = main(["explain", str(town / "a.mcap"), "--time", "0.3", "--out", str(png), "--model", str(town / "bad")])
    err = capsys.readouterr().err
    assert rc == 2 and "lacks the checkpoint's channels ['a', 'b', 'c']" in err
