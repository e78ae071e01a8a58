"""``mapcheck simulate world|stale`` (``drive`` is added to the same group by simulate_drive.py)."""

from __future__ import annotations

import json
from pathlib import Path

import click

from mapcheck.errors import InputError
from mapcheck.sim.styles import STYLES


@click.group("simulate")
def simulate() -> None:
    """Simulate towns, drives and stale maps with ground truth."""


def _origin(text: str | None) -> tuple[float, float]:
    from mapcheck.hdmap.frames import parse_origin
    from mapcheck.sim.synth import DEFAULT_ORIGIN

    return parse_origin(text) if text else DEFAULT_ORIGIN


@simulate.command("world")
@click.option("--seed", type=int, default=None, help="Random seed (required for synthetic towns).")
@click.option("--style", type=click.Choice(list(STYLES)), default="grid", show_default=True)
@click.option("--size", "size_m", type=float, default=1000.0, show_default=True, help="Town edge length in metres.")
@click.option("--origin", default=None, help="Geo origin LAT,LON of the map frame [default: 49.0,8.4].")
@click.option(
    "--from-map",
    "from_map",
    type=click.Path(),
    default=None,
    help="Build the world around this Lanelet2 map (a file or a maps/<name> folder) instead of a synthetic town.",
)
@click.option("--out", "out_dir", type=click.Path(file_okay=False), required=True, help="Output folder.")
@click.option("--json", "as_json", is_flag=True, help="Print facts about the world as JSON.")
def world_cmd(
    seed: int | None, style: str, size_m: float, origin: str | None, from_map: str | None, out_dir: str, as_json: bool
) -> None:
    """Write DIR/map.osm, map_projector_info.yaml, map.geojson and world.json."""
    if from_map:
        from mapcheck.sim.from_map import simulate_world_from_map

        world = simulate_world_from_map(from_map, out_dir, seed if seed is not None else 0)
    else:
        if seed is None:
            raise InputError("--seed is required for a synthetic town", hint="pass --seed N (or --from-map MAP)")
        from mapcheck.sim.synth import simulate_world

        world = simulate_world(out_dir, seed, style, size_m, _origin(origin))
    faint = sum(1 for s in world.stop_lines_truth if s.visibility < 0.3)
    facts = {
        "out": str(Path(out_dir)),
        "style": world.style,
        "seed": world.seed,
        "origin": {"lat": world.origin_lat, "lon": world.origin_lon},
        "bounds_m": list(world.bounds_m),
        "intersections": len(world.intersections),
        "uncontrolled_intersections": sum(1 for i in world.intersections if i.get("control") == "none"),
        "stop_lines": len(world.stop_lines_truth),
        "faint_stop_lines": faint,
        "crosswalks": len(world.crosswalk_paths),
        "buildings": len(world.buildings),
        "trees": len(world.trees),
        "parked_cars": len(world.parked_cars),
    }
    if as_json:
        click.echo(json.dumps(facts, indent=2))
    else:
        click.echo(
            f"world {facts['style']} seed {facts['seed']}: {facts['intersections']} intersections "
            f"({facts['uncontrolled_intersections']} uncontrolled), {facts['stop_lines']} stop lines "
            f"({faint} faint), {facts['crosswalks']} crosswalks -> {out_dir}"
        )


@simulate.command("stale")
@click.argument("map_path", metavar="MAP", type=click.Path(dir_okay=False))
@click.option("--seed", type=int, required=True, help="Random seed.")
@click.option("--out", "out_path", type=click.Path(dir_okay=False), required=True, help="The stale map (.osm).")
@click.option("--truth", "truth_path", type=click.Path(dir_okay=False), required=True, help="Ground truth JSON.")
@click.option("--moved", type=click.IntRange(min=0), default=None, help="Stop lines to move [default: ~15%].")
@click.option("--deleted", type=click.IntRange(min=0), default=None, help="Stop lines to delete [default: ~10%].")
@click.option("--added", type=click.IntRange(min=0), default=None, help="Stop lines to add [default: ~10%].")
@click.option("--json", "as_json", is_flag=True, help="Print the change counts as JSON.")
def stale_cmd(
    map_path: str,
    seed: int,
    out_path: str,
    truth_path: str,
    moved: int | None,
    deleted: int | None,
    added: int | None,
    as_json: bool,
) -> None:
    """Write the stale map a map team would still hold, and TRUTH.json listing every change."""
    from mapcheck.sim.stale import make_stale_map

    truth = make_stale_map(map_path, out_path, truth_path, seed, moved=moved, deleted=deleted, added=added)
    counts = truth["counts"]
    if as_json:
        click.echo(json.dumps({"out": out_path, "truth": truth_path, "counts": counts}, indent=2))
    else:
        click.echo(
            f"stale map: {counts['moved']} moved, {counts['deleted']} deleted, {counts['added']} added -> {out_path}"
        )


COMMANDS: list[click.Command] = [simulate]
