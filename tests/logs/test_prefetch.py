"""Replay in a second process (logs/prefetch.py) gives exactly the in-process frames and issues."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mapcheck.config import Config
from mapcheck.errors import LogError, RunError
from mapcheck.logs import framing, prefetch
from mapcheck.logs.replay import open_log
from mapcheck.logs.types import SensorFrame
from tests.logs.helpers import DT_NS, T0_NS, write_log

pytestmark = pytest.mark.skipif(not prefetch.available(), reason="no fork on this platform")


def _frames(path: Path, pf: bool) -> tuple[list[SensorFrame], list[str]]:
    with open_log(path) as r:
        frames = list(r.frames(prefetch=pf))
        return frames, [str(i) for i in r.issues]


def _same(a: SensorFrame, b: SensorFrame) -> None:
    assert a.stamp_ns == b.stamp_ns and a.pose_source == b.pose_source
    assert np.array_equal(a.sweep.points_sensor, b.sweep.points_sensor, equal_nan=True)
    assert np.array_equal(a.sweep.intensity, b.sweep.intensity, equal_nan=True)
    assert np.array_equal(a.map_T_base.matrix, b.map_T_base.matrix)
    assert np.array_equal(a.base_T_sensor.matrix, b.base_T_sensor.matrix)
    assert sorted(a.ground) == sorted(b.ground)
    for k, ga in a.ground.items():
        gb = b.ground[k]
        assert ga.stamp_ns == gb.stamp_ns and np.array_equal(ga.values, gb.values, equal_nan=True)
    assert (a.tracks is None) == (b.tracks is None)
    if a.tracks is not None and b.tracks is not None:
        assert np.array_equal(a.tracks.xy_m, b.tracks.xy_m)


@pytest.mark.parametrize(("fmt", "name"), [("mcap", "a.mcap"), ("ros1", "a.bag"), ("sqlite3", "a.db3")])
def test_same_frames_and_issues(tmp_path: Path, fmt: str, name: str) -> None:
    # a time gap (frames skipped with an issue) and camera layers that repeat across sweeps
    stamps = [T0_NS + k * DT_NS for k in range(12)] + [T0_NS + (k + 20) * DT_NS for k in range(12)]
    path = write_log(tmp_path / name, fmt, stamps=stamps)
    a, ia = _frames(path, False)
    b, ib = _frames(path, True)
    assert len(a) == len(b) > 10
    for x, y in zip(a, b, strict=True):
        _same(x, y)
    assert ia == ib and any("gap" in i for i in ia)


def test_many_frames_cycle_the_ring_and_the_layer_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(prefetch, "_CACHE_MAX", 3)  # prune often: both sides must stay in step
    path = write_log(tmp_path / "a.mcap", n=3 * prefetch.N_SLOTS + 5)
    a, _ = _frames(path, False)
    b, _ = _frames(path, True)
    assert len(a) == len(b) == 3 * prefetch.N_SLOTS + 5
    for x, y in zip(a, b, strict=True):
        _same(x, y)


def _shm_count() -> int:
    return len(os.listdir("/dev/shm")) if os.path.isdir("/dev/shm") else 0


def test_stopping_early_ends_the_child_and_frees_the_ring(tmp_path: Path) -> None:
    path = write_log(tmp_path / "a.mcap", n=30)
    before = _shm_count()
    with open_log(path) as r:
        it = r.frames(prefetch=True)
        first = next(it)
        it.close()  # type: ignore[attr-defined]
    assert first.stamp_ns == T0_NS
    assert _shm_count() == before


def test_child_errors_reach_the_parent(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = write_log(tmp_path / "a.mcap", n=6)
    real = framing.run_frames

    def failing(exc: Exception) -> Any:  # noqa: ANN401 - a stand-in with run_frames' signature
        def run(*args: Any, **kw: Any) -> Iterator[SensorFrame]:
            gen = real(*args, **kw)
            yield next(gen)
            raise exc

        return run

    for exc, cls, text in ((LogError("sweep data broken", where="x.mcap"), LogError, "sweep data broken"),
                           (ZeroDivisionError("boom"), RunError, "ZeroDivisionError: boom")):
        monkeypatch.setattr(framing, "run_frames", failing(exc))
        with open_log(path) as r:
            got = []
            with pytest.raises(cls, match=text):
                for f in r.frames(prefetch=True):
                    got.append(f)
        assert len(got) == 1


def test_config_turns_it_off(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = write_log(tmp_path / "a.mcap", n=4)

    def no_fork(*args: Any, **kw: Any) -> Iterator[SensorFrame]:
        raise AssertionError("prefetch used although the config turned it off")
        yield  # pragma: no cover

    monkeypatch.setattr(prefetch, "prefetch_frames", no_fork)
    cfg = Config.default().merged({"logs": {"prefetch": False}})
    with open_log(path, cfg) as r:
        assert len(list(r.frames())) == 4


def test_no_room_in_shared_memory_means_in_process(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    class _Full:
        f_bavail, f_frsize = 10, 4096

    monkeypatch.setattr(prefetch.os, "statvfs", lambda path: _Full())
    assert not prefetch.available()
    path = write_log(tmp_path / "a.mcap", n=4)
    with open_log(path) as r:
        assert len(list(r.frames())) == 4


@pytest.mark.parametrize("slow_consumer", [False, True])
def test_fusion_prepared_in_the_replay_process_is_the_in_process_fusion(tmp_path: Path, slow_consumer: bool) -> None:
    # the lidar work that needs no accumulator runs in the child (Fuser.prepare_frame) on the frames it sends
    # while the parent is behind, and in the parent on the others; the grids are identical either way
    import time

    from mapcheck.grid.fusion import Fuser

    path = write_log(tmp_path / "a.mcap", n=3 * prefetch.N_SLOTS + 3)
    grids = []
    for pf in (False, True):
        with open_log(path) as r:
            fuser = Fuser()
            prepared = 0
            for frame in r.frames(prefetch=pf, prepare=fuser.prepare_frame):
                prepared += "lidar" in frame.prepared
                # numpy's own dtype instances, not unpickled copies: ufunc.at is 20x slower on those
                assert frame.sweep.intensity.dtype is np.dtype(np.float32)
                if slow_consumer:
                    time.sleep(0.05)  # the ring fills: the child prepares what it sends
                fuser.update(frame)
            if not pf:
                assert prepared == 0  # in-process, the fuser prepares each frame itself
            elif slow_consumer:
                assert prepared >= fuser.n_frames - prefetch.N_SLOTS - 1
            else:
                assert prepared >= 1  # the first frame; the rest depends on which side is faster
            grids.append(fuser.snapshot())
    a, b = grids
    assert a.valid == b.valid and a.valid["lidar"]
    assert np.array_equal(a.grid, b.grid)
    assert float(a.grid[a.channels.index("occupancy")].std()) > 0.01  # something was fused
