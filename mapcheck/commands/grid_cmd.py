"""``mapcheck grid LOG... --time T [--map MAP] --out X.png|X.npz``: one fused grid, drawn or saved."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from mapcheck.config import Config
from mapcheck.errors import InputError

if TYPE_CHECKING:
    from mapcheck.grid.fusion import GridFrame
    from mapcheck.typing import FloatArray


def stop_lines_in_ego(hdmap: Any, frame: GridFrame) -> list[FloatArray]:
    """The map's stop lines (map frame) transformed into the grid's ego frame, those near the grid only."""
    import numpy as np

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
    import numpy as np

    from mapcheck.grid.at_time import fuse_log_at
    from mapcheck.grid.fusion import Fuser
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
    fuser = Fuser(config=config)
    frame, issues = fuse_log_at(list(logs), time_s, config, fuser, None if hdmap is None else hdmap.frame,
                                progress=not quiet and sys.stderr.isatty())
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
