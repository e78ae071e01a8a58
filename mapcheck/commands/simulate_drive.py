"""``mapcheck simulate drive DIR --duration S --seed N --out LOG``: a simulated drive log through a world."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from mapcheck.commands.simulate_cmd import simulate

COMMANDS: list[click.Command] = []  # ``drive`` joins the ``simulate`` group registered by simulate_cmd


@simulate.command("drive")
@click.argument("world_dir", metavar="DIR", type=click.Path(file_okay=False))
@click.option("--duration", "duration_s", type=float, required=True, help="Simulated seconds.")
@click.option("--seed", type=int, required=True, help="Random seed (same seed, same log).")
@click.option("--out", "out", type=click.Path(), required=True,
              help="Log path: .mcap / .db3 file, a rosbag2 folder, or a ROS 1 .bag.")
@click.option("--format", "fmt", type=click.Choice(["mcap", "sqlite3", "ros1"]), default="mcap", show_default=True)
@click.option("--passes", type=int, default=1, show_default=True,
              help="Drive through the focus intersection this many times, each from another approach.")
@click.option("--beams", type=click.Choice(["32", "64", "128"]), default="32", show_default=True,
              help="Lidar beams.")
@click.option("--vehicles", type=int, default=-1, help="Vehicles around the ego [default: from world.json].")
@click.option("--pedestrians", type=int, default=-1, help="Pedestrians around the ego [default: from world.json].")
@click.option("--loc-noise", "loc_noise_m", type=float, default=0.05, show_default=True,
              help="Localization drift (std, metres) of the published odometry.")
@click.option("--json", "as_json", is_flag=True, help="Print facts about the drive as JSON.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
def drive(world_dir: str, duration_s: float, seed: int, out: str, fmt: str, passes: int, beams: str,
          vehicles: int, pedestrians: int, loc_noise_m: float, as_json: bool, quiet: bool) -> None:
    """Drive the ego through DIR's town and write lidar, pose, GNSS, tracks and camera layers to a log."""
    from mapcheck.sim.drive import DriveConfig, simulate_drive

    cfg = DriveConfig(duration_s=duration_s, seed=seed, passes=passes, beams=int(beams), fmt=fmt,
                      n_vehicles=vehicles, n_pedestrians=pedestrians, loc_noise_m=loc_noise_m)
    show = not quiet and not as_json and sys.stderr.isatty()
    if show:
        from tqdm import tqdm

        bar = tqdm(total=round(duration_s, 1), unit="sim s", file=sys.stderr)

        def progress(t_s: float) -> None:
            bar.n = round(t_s, 1)
            bar.refresh()

        try:
            summary = simulate_drive(Path(world_dir), Path(out), cfg, progress)
        finally:
            bar.close()
    else:
        summary = simulate_drive(Path(world_dir), Path(out), cfg)
    facts = summary.to_json()
    if as_json:
        click.echo(json.dumps(facts, indent=2))
    else:
        n = sum(summary.messages.values())
        click.echo(
            f"drive {duration_s:g} s, {summary.distance_m:.0f} m, {summary.full_stops} full stops, "
            f"{len(summary.stop_lines_passed)} stop lines passed, {summary.passes_done} pass(es) through "
            f"{summary.focus_intersection}: {n} messages -> {out}"
        )


simulate.add_command(drive)
