"""``mapcheck simulate drive DIR --duration S --seed N --out LOG``: a simulated drive log through a world."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from mapcheck.commands.simulate_cmd import simulate

# the names of mapcheck.sim.lidar.LIDAR_PROFILES, here so that the CLI starts without numpy (a test checks they match)
LIDAR_PROFILE_NAMES = ("even-32", "even-64", "even-128", "vlp32c", "vlp32c-ideal", "hdl64", "hdl64-ideal", "pandar128",
                       "pandar128-ideal")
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
@click.option("--beams", type=click.Choice(["32", "64", "128"]), default=None,
              help="Lidar beams spread evenly over -25..+15 deg (the even-N profile)  [default: 32]")
@click.option("--lidar", "lidar_profile", type=click.Choice(list(LIDAR_PROFILE_NAMES)), default=None,
              help="Lidar profile: a real beam table, calibrated realism unless -ideal (docs/simulator.md) "
                   "[default: even-32]")
@click.option("--vehicles", type=int, default=-1, help="Vehicles around the ego [default: from world.json].")
@click.option("--pedestrians", type=int, default=-1, help="Pedestrians around the ego [default: from world.json].")
@click.option("--loc-noise", "loc_noise_m", type=float, default=0.05, show_default=True,
              help="Localization drift (std, metres) of the published odometry.")
@click.option("--camera", "camera_images", type=click.Choice(["none", "front", "ring"]), default="none",
              show_default=True, help="Camera images to write: JPEG CompressedImage + CameraInfo + /tf_static "
              "(front: camera0; ring: camera0..camera5).")
@click.option("--camera-hz", "camera_images_hz", type=int, default=10, show_default=True,
              help="Camera image rate (must divide the lidar rate).")
@click.option("--ground-layers/--no-ground-layers", "ground_layers", default=True, show_default=True,
              help="Write the ready-made BEV ground layers (/perception/ground/markings, .../semantics).")
@click.option("--json", "as_json", is_flag=True, help="Print facts about the drive as JSON.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
def drive(world_dir: str, duration_s: float, seed: int, out: str, fmt: str, passes: int, beams: str | None,
          lidar_profile: str | None, vehicles: int, pedestrians: int, loc_noise_m: float, camera_images: str,
          camera_images_hz: int, ground_layers: bool, as_json: bool, quiet: bool) -> None:
    """Drive the ego through DIR's town and write lidar, pose, GNSS, tracks and camera layers to a log."""
    from mapcheck.sim.drive import DriveConfig, simulate_drive

    if beams is not None and lidar_profile is not None:
        raise click.UsageError("give --beams or --lidar, not both (--beams N is --lidar even-N)")
    cfg = DriveConfig(duration_s=duration_s, seed=seed, passes=passes, beams=int(beams or 32), fmt=fmt,
                      n_vehicles=vehicles, n_pedestrians=pedestrians, loc_noise_m=loc_noise_m,
                      lidar_profile=lidar_profile, camera_images=camera_images, camera_images_hz=camera_images_hz,
                      ground_layers=ground_layers)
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
