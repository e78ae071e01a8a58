"""``mapcheck grid LOG... --time T [--map MAP] --out X.png|X.npz``: one fused grid, drawn or saved."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import click
import numpy as np

from mapcheck.config import Config
from mapcheck.errors import InputError, LogError
from mapcheck.grid.fusion import Fuser, GridFrame
from mapcheck.logs.types import SensorFrame
from mapcheck.typing import FloatArray

NS = 1_000_000_000


def _open_replay(paths: list[str], config: Config, map_frame: Any = None) -> Any:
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


def fuse_until(frames: Iterator[SensorFrame], time_s: float, start_ns: int | None, fuser: Fuser) -> GridFrame:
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


def stop_lines_in_ego(hdmap: Any, frame: GridFrame) -> list[FloatArray]:
    """The map's stop lines (map frame) transformed into the grid's ego frame, those near the grid only."""
    ego_T_map = frame.map_T_ego.inverse()
    reach = max(frame.spec.ahead_m, frame.spec.behind_m) + frame.spec.side_m
    out = []
    for sl in hdmap.stop_lines.values():
        xy = np.asarray(sl.xy_m, dtype=np.float64)
        e = ego_T_map.apply(np.column_stack([xy, np.zeros(len(xy))]))[:, :2]
        if np.min(np.abs(e).max(axis=1)) <= reach:
            out.append(e)
    return out


@click.command("grid")
@click.argument("logs", nargs=-1, required=True, type=click.Path(exists=True))
@click.option("--time", "time_s", type=float, required=True, help="Seconds after the log start.")
@click.option("--map", "map_path", type=click.Path(exists=True, dir_okay=False), help="Overlay this map's stop lines.")
@click.option("--out", "out_path", type=click.Path(dir_okay=False), required=True, help="X.png (picture) or X.npz.")
@click.option("--config", "config_path", type=click.Path(dir_okay=False), help="A TOML config to overlay.")
@click.option("--quiet", is_flag=True, help="No summary line.")
def grid_command(
    logs: tuple[str, ...], time_s: float, map_path: str | None, out_path: str, config_path: str | None, quiet: bool
) -> None:
    """Fuse LOG (one log, possibly split into several files) up to --time and draw or save the grid."""
    from mapcheck.grid.render import save_npz, save_png

    suffix = Path(out_path).suffix.lower()
    if suffix not in (".png", ".npz"):
        raise InputError(f"--out must end in .png or .npz, got {out_path!r}", hint="e.g. --out grid.png")
    if not np.isfinite(time_s) or time_s < 0:
        raise InputError(f"--time must be a non-negative number of seconds, got {time_s}")
    config = Config.load(config_path)
    hdmap = None
    if map_path:
        from mapcheck.hdmap import load_map

        hdmap = load_map(map_path, config)
    replay = _open_replay(list(logs), config, None if hdmap is None else hdmap.frame)
    try:
        start = _log_start_ns(replay)
        end = None if start is None else start + int(round(time_s * NS))
        fuser = Fuser(config=config)
        frames = _frames(replay, end)
        if not quiet and sys.stderr.isatty():
            from tqdm import tqdm

            frames = iter(tqdm(frames, unit="sweep", desc="fusing", leave=False))
        try:
            frame = fuse_until(frames, time_s, start, fuser)
        except LogError as exc:
            raise _with_replay_issues(exc, replay) from exc
        issues = list(getattr(replay, "issues", []) or [])
    finally:
        close = getattr(replay, "close", None)
        if callable(close):
            close()
    if suffix == ".npz":
        save_npz(out_path, frame)
    else:
        save_png(out_path, frame, stop_lines_in_ego(hdmap, frame) if hdmap is not None else None)
    if issues and not quiet:
        click.echo(f"mapcheck: warning: {len(issues)} replay issue(s); run `mapcheck inspect` on the log", err=True)
    if not quiet:
        flags = ", ".join(f"{k}={'yes' if v else 'no'}" for k, v in frame.valid.items())
        derived = " (tracks derived from lidar)" if frame.tracks_derived else ""
        click.echo(f"wrote {out_path}: {fuser.n_frames} sweeps fused, {flags}{derived}", file=sys.stdout)


COMMANDS: list[click.Command] = [grid_command]
