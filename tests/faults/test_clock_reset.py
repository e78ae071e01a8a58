"""Fault 1: after the sensor clock resets mid-log, inference frames still come for the rest of the log."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mapcheck.config import Config
from mapcheck.grid.spec import GridSpec
from mapcheck.logs.replay import open_log
from mapcheck.validate.inputs import LogInput
from mapcheck.validate.process import ReplayStats, iter_predictions
from tests.logs.helpers import DT_NS, NS, T0_NS, as_written, write_log


class _Meta:
    path = Path("fake.safetensors")
    meta: dict[str, object] = {"inference": {}}


class _Zeros:
    """A stand-in predictor: no network, zero probability everywhere."""

    spec = GridSpec()
    batch_size = 2
    checkpoint = _Meta()

    def predict(self, grids: np.ndarray, channels: Sequence[str] | None = None) -> np.ndarray:
        return np.zeros((grids.shape[0], *grids.shape[2:]), np.float32)


def _reset_log(tmp_path: Path) -> Path:
    """40 sweeps (4 s) at T0, then the clock jumps back 100 s and 40 more sweeps follow (log time runs on)."""
    stamps = [T0_NS + k * DT_NS for k in range(40)] + [T0_NS - 100 * NS + k * DT_NS for k in range(40)]
    return as_written(write_log(tmp_path / "reset.db3", "sqlite3", stamps=stamps, pose_stamps=stamps))


def test_inference_resumes_after_clock_reset(tmp_path: Path) -> None:
    log = _reset_log(tmp_path)
    cfg = Config.default().merged({"logs": {"prefetch": False}})
    stats = ReplayStats()
    out = list(iter_predictions(LogInput((log,)), _Zeros(), cfg, stats))
    first = [g.stamp_ns for g, _, _ in out if g.stamp_ns >= T0_NS]
    second = [g.stamp_ns for g, _, _ in out if g.stamp_ns < T0_NS]
    assert len(first) >= 3
    assert len(second) >= 3, "no inference frames after the clock reset"
    assert all(b - a >= NS for a, b in zip(second, second[1:], strict=False))  # still at inference_hz (1 Hz)
    assert any("clock_backwards" in i and "/sensing/lidar/points" in i for i in stats.issues)


def test_replay_keeps_the_sweeps_after_a_reset(tmp_path: Path) -> None:
    with open_log(_reset_log(tmp_path)) as r:
        got = [f.stamp_ns for f in r.frames(prefetch=False)]
        resets = [i for i in r.issues if i.kind == "clock_backwards"]
    assert len([s for s in got if s < T0_NS]) >= 38  # the new clock's sweeps are not lost
    assert resets and {i.topic for i in resets} >= {"/sensing/lidar/points"}
    assert all(i.stamp_ns == T0_NS - 100 * NS for i in resets)
