"""``mapcheck grid`` in-process: PNG and NPZ outputs, the stop-line overlay, errors, and a real written log."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pytest

from mapcheck.cli import main
from mapcheck.geo import SE2, MapFrame
from mapcheck.grid import at_time
from mapcheck.grid.fusion import CHANNELS, Fuser
from mapcheck.logs.types import PoseSample, SensorFrame
from tests.grid.synthetic import Box, Paint, make_frame, tracks_of

NS = 1_000_000_000
T0 = 1_700_000_000 * NS


def _frames(n: int = 12) -> list[SensorFrame]:
    out = []
    for i in range(n):
        t = T0 + i * NS // 10
        ego = SE2(2.0 * i * 0.1 * 5, 0.0, 0.1)
        tr = tracks_of(t, [3], [[25.0, -10.0 + 8.0 * i * 0.1]], [[0.0, 8.0]])
        out.append(make_frame(t, ego, [Box(20.0, 6.0, 0.0, 3.0, 2.0, 0.0, 1.5)], [Paint(15.0, 0.0, 0.1, 0.6, 7.0)],
                              tracks=tr, n_beams=32, n_azimuth=720))
    return out


@dataclass
class FakeReplay:
    frames_list: list[SensorFrame]
    start_ns: int = T0
    issues: list[str] = field(default_factory=list)
    closed: bool = False

    def frames(self, start_ns=None, end_ns=None):
        for f in self.frames_list:
            if end_ns is None or f.stamp_ns <= end_ns:
                yield f

    def close(self):
        self.closed = True


@pytest.fixture
def fake(monkeypatch):
    rep = FakeReplay(_frames())
    monkeypatch.setattr(at_time, "open_replay", lambda paths, config, map_frame=None: rep)
    return rep


@pytest.fixture
def log_path(tmp_path):
    p = tmp_path / "drive.mcap"
    p.write_bytes(b"")  # only has to exist for click; the fake replay reads nothing
    return p


def test_npz_output(fake, log_path, tmp_path, capsys):
    out = tmp_path / "g.npz"
    rc = main(["grid", str(log_path), "--time", "0.55", "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    assert fake.closed
    z = np.load(out, allow_pickle=False)
    assert z["grid"].shape == (len(CHANNELS), 320, 256) and z["grid"].dtype == np.float32
    assert tuple(str(c) for c in z["channels"]) == CHANNELS
    assert float(z["resolution_m"]) == 0.26
    assert json.loads(str(z["gridspec"]))["ahead_m"] == 58.24
    assert int(z["stamp_ns"]) == T0 + 5 * NS // 10  # frames up to 0.55 s: 0.0 .. 0.5
    # Same as fusing the same frames directly.
    f = Fuser()
    for fr in fake.frames_list[:6]:
        f.update(fr)
    g = f.snapshot()
    np.testing.assert_allclose(z["grid"], g.grid, atol=1e-6)
    np.testing.assert_allclose(z["map_T_ego"], g.map_T_ego.matrix)
    assert json.loads(str(z["valid"])) == {"lidar": True, "camera": False, "tracks": True}
    assert "wrote" in capsys.readouterr().out


@dataclass
class _SL:
    xy_m: np.ndarray


@dataclass
class _Map:
    stop_lines: dict
    frame: MapFrame = field(default_factory=MapFrame.local)


def test_png_with_stop_line_overlay(fake, log_path, tmp_path, monkeypatch):
    import mapcheck.hdmap

    last = fake.frames_list[5]
    ego = last.map_T_base.to_se2()
    line_ego = np.array([[15.0, -3.0], [15.0, 3.0]])
    hd = _Map({7: _SL(ego.apply(line_ego))})
    monkeypatch.setattr(mapcheck.hdmap, "load_map", lambda path, config: hd)
    map_file = tmp_path / "m.osm"
    map_file.write_text("<osm/>")
    out = tmp_path / "g.png"
    assert main(["grid", str(log_path), "--time", "0.5", "--map", str(map_file), "--out", str(out), "--quiet"]) == 0
    img = cv2.imread(str(out))
    assert img is not None and img.shape[0] >= 320 and img.shape[1] >= 5 * 256
    # In the first tile (below its label strip) the red overlay lies at the line's GridSpec cells.
    from mapcheck.grid.spec import GridSpec

    spec = GridSpec()
    r, c, _ = spec.ego_to_index(np.array([[15.0, 0.0], [15.0, 2.0], [30.0, 0.0]]))
    tile = img[22 : 22 + 320, :256]
    red = (tile[..., 2] == 255) & (tile[..., 1] == 0) & (tile[..., 0] == 0)
    assert red[r[0], c[0]] and red[r[1], c[1]] and not red[r[2], c[2]]


def test_bad_inputs(fake, log_path, tmp_path, capsys):
    assert main(["grid", str(log_path), "--time", "1", "--out", str(tmp_path / "x.jpg")]) == 2
    assert ".png or .npz" in capsys.readouterr().err
    assert main(["grid", str(log_path), "--time", "30", "--out", str(tmp_path / "x.npz")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("mapcheck: error:") and "--time" in err and "Traceback" not in err
    assert not (tmp_path / "x.npz").exists()


def test_help():
    assert main(["grid", "--help"]) == 0


def test_real_written_log_end_to_end(tmp_path, capsys):
    """Write the synthetic frames into an mcap with the project's LogWriter and replay it through the CLI."""
    writer = pytest.importorskip("mapcheck.logs.writer")
    pytest.importorskip("mapcheck.logs.replay")
    frames = _frames(8)
    log = tmp_path / "sim.mcap"
    with writer.LogWriter(log, "mcap") as w:
        w.write_static_tf(T0, "base_link", "lidar", frames[0].base_T_sensor)
        for fr in frames:
            w.write_pose(PoseSample(fr.stamp_ns, fr.map_T_base))
            w.write_lidar(fr.sweep)
            assert fr.tracks is not None
            w.write_tracks(fr.tracks)
        last = frames[-1]
        w.write_pose(PoseSample(last.stamp_ns + NS // 10, last.map_T_base))
    out = tmp_path / "g.npz"
    rc = main(["grid", str(log), "--time", "0.45", "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    z = np.load(out, allow_pickle=False)
    f = Fuser()
    for fr in frames[:5]:
        f.update(fr)
    g = f.snapshot()
    assert int(z["stamp_ns"]) == g.stamp_ns
    occ_cli, occ_ref = z["grid"][0], g.grid[0]
    assert np.mean(np.abs(occ_cli - occ_ref) < 0.05) > 0.98
    assert math.isclose(float(np.mean(z["grid"][1] > 0)), float(np.mean(g.grid[1] > 0)), rel_tol=0.1)
    assert Path(out).stat().st_size > 1000


def test_render_labels_flag_missing_and_derived_groups():
    from mapcheck.grid.render import render, tiles

    f = Fuser()
    f.update(make_frame(T0, SE2(), [Box(15.0, 0.0, 0.0, 2.0, 2.0, 0.0, 1.5)], n_beams=16, n_azimuth=256))
    g = f.snapshot()
    labels = dict(tiles(g))
    assert "markings (no data)" in labels and "occupancy" in labels
    assert "traffic_density (from lidar)" in labels and "traffic direction" in labels
    img = render(g)
    assert img.dtype == np.uint8 and img.shape[2] == 3


def test_all_sweeps_skipped_names_the_replay_reason(monkeypatch, log_path, tmp_path, capsys):
    @dataclass
    class Issue:
        message: str
        skipped_frames: int = 1

    rep = FakeReplay([], issues=[Issue("sweep at 12.0 s has no pose"), Issue("sweep at 12.1 s has no pose")])
    monkeypatch.setattr(at_time, "open_replay", lambda paths, config, map_frame=None: rep)
    assert main(["grid", str(log_path), "--time", "1", "--out", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err
    assert "2 sweep(s) skipped" in err and "has no pose" in err and "Traceback" not in err
