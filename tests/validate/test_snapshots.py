"""The evidence store keeps one PNG snapshot per ``[validate] snapshot_every_s`` of log time, and the report
shows the kept snapshot nearest each change's decisive frame."""

from __future__ import annotations

from pathlib import Path

import pytest

from mapcheck.config import Config
from mapcheck.model.checkpoint import DEFAULT_CHECKPOINT, checkpoint_paths
from mapcheck.validate.inputs import LogInput
from mapcheck.validate.run import _decisive_snapshots, validate
from tests.hdmap.osm_fixtures import OsmBuilder, crossing
from tests.logs.helpers import write_log

if not checkpoint_paths(DEFAULT_CHECKPOINT)[0].is_file():
    pytest.skip("the default checkpoint is not installed", allow_module_level=True)


def _config(every_s: float) -> Config:
    d = Config.default().values
    return Config({**d, "validate": {**d["validate"], "inference_hz": 2.0, "snapshot_every_s": every_s}})


def test_snapshots_are_kept_once_per_interval(tmp_path: Path) -> None:
    b = OsmBuilder()
    crossing(b)
    m = b.write(tmp_path / "map.osm")
    log = LogInput((write_log(tmp_path / "drive.mcap", n=120),))  # 12 s at 10 Hz, frames at 2 Hz
    every = validate([log], m, tmp_path / "a" / "r", config=_config(0.0), store=tmp_path / "a" / "store").results[0]
    sparse = validate([log], m, tmp_path / "b" / "r", config=_config(5.0), store=tmp_path / "b" / "store").results[0]
    assert len(every.snapshots) == len(every.frames) >= 20
    kept = sorted(sparse.snapshots)
    assert 2 <= len(kept) <= 3
    assert all(b - a >= 5 * 10**9 for a, b in zip(kept, kept[1:], strict=False))
    assert kept[0] == sparse.frames[0].stamp_ns
    assert len(list((tmp_path / "b" / "store" / "snapshots").rglob("*.png"))) == len(kept)
    # the report takes the kept snapshot nearest the decisive frame (same log, within the window given)
    from mapcheck.changes.findings import Finding

    stamp = sparse.frames[3].stamp_ns
    f = Finding("missing", 7, "i", 0.99, 3, 0, None, None, decisive_frames=((sparse.log, stamp),))
    got = _decisive_snapshots([f], [sparse], within_ns=5 * 10**9)
    nearest = min(kept, key=lambda s: abs(s - stamp))
    assert got == {"7": sparse.snapshots[nearest].read_bytes()}
    assert _decisive_snapshots([f], [sparse], within_ns=1) == {}
