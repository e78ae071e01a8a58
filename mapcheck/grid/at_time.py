"""Fuse a log up to a moment: the one fused grid behind ``mapcheck grid`` and ``mapcheck explain``."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import Any

import numpy as np

from mapcheck.config import Config
from mapcheck.errors import LogError
from mapcheck.grid.fusion import Fuser, GridFrame
from mapcheck.logs.types import SensorFrame

NS = 1_000_000_000


def open_replay(paths: list[str], config: Config, map_frame: Any = None) -> Any:
    """The log replay (``mapcheck.logs.replay.open_log``); a seam for tests."""
    from mapcheck.logs.replay import open_log

    return open_log(paths, config, map_frame)


def _log_start_ns(replay: Any) -> int | None:
    v = getattr(replay, "start_ns", None)
    return int(v) if isinstance(v, int | np.integer) else None


def _frames(replay: Any, end_ns: int | None) -> Iterator[SensorFrame]:
    """``replay.frames`` limited to ``end_ns`` where the replay supports it (so later sweeps are not decoded)."""
    if end_ns is None:
        return iter(replay.frames())
    try:
        return iter(replay.frames(None, end_ns))
    except TypeError:
        return iter(replay.frames())


def fuse_until(frames: Iterable[SensorFrame], time_s: float, start_ns: int | None, fuser: Fuser) -> GridFrame:
    """Fuse every frame up to ``time_s`` seconds after the log start (default: the first frame's stamp)."""
    target: int | None = None if start_ns is None else start_ns + int(round(time_s * NS))
    last: int | None = None
    for frame in frames:
        if target is None:
            target = frame.stamp_ns + int(round(time_s * NS))
        if frame.stamp_ns > target:
            break
        fuser.update(frame)
        last = frame.stamp_ns
    if last is None or target is None:
        raise LogError(
            f"no lidar frame at or before --time {time_s:g} s",
            hint="use a later --time (see `mapcheck inspect LOG` for the duration)",
        )
    if target - last > 2 * NS:
        span = (last - (target - int(round(time_s * NS)))) / NS
        raise LogError(
            f"the log's frames end {span:.1f} s after its start, before --time {time_s:g} s",
            hint=f"use --time <= {span:.1f}",
        )
    return fuser.snapshot()


def _with_replay_issues(exc: LogError, replay: Any) -> LogError:
    """Name the replay's reason when sweeps were skipped (e.g. no pose for them)."""
    issues = [i for i in (getattr(replay, "issues", []) or []) if getattr(i, "skipped_frames", 0)]
    if not issues:
        return exc
    skipped = sum(int(i.skipped_frames) for i in issues)
    return LogError(f"{exc.what} ({skipped} sweep(s) skipped by the replay, e.g. {issues[0].message})",
                    where=exc.where, hint="run `mapcheck inspect LOG` for the replay issues")


def fuse_log_at(
    paths: list[str], time_s: float, config: Config, fuser: Fuser, map_frame: Any = None, progress: bool = False
) -> tuple[GridFrame, list[Any]]:
    """Open a log, fuse it up to ``time_s`` seconds after its start; the grid there and the replay's issues.

    A LogError for a time the log does not reach names the replay's skipped sweeps, when there were any.
    """
    replay = open_replay(paths, config, map_frame)
    try:
        start = _log_start_ns(replay)
        end = None if start is None else start + int(round(time_s * NS))
        frames: Iterable[SensorFrame] = _frames(replay, end)
        if progress:
            from tqdm import tqdm

            frames = tqdm(frames, unit="sweep", desc="fusing", leave=False)
        try:
            frame = fuse_until(frames, time_s, start, fuser)
        except LogError as exc:
            raise _with_replay_issues(exc, replay) from exc
        return frame, list(getattr(replay, "issues", []) or [])
    finally:
        close = getattr(replay, "close", None)
        if callable(close):
            close()
