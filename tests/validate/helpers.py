"""A small simulated town with short drives, shared by the validate tests."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from mapcheck.sim.drive import DriveConfig, simulate_drive
from mapcheck.sim.synth import simulate_world


def small_town(d: Path, seeds: Sequence[int], duration_s: float = 10.0) -> tuple[Path, list[Path]]:
    """(map path, drive logs): a 250 m grid town (seed 11) and one ``duration_s`` drive per seed."""
    simulate_world(d / "world", 11, "grid", 250.0, (49.0, 8.4))
    logs = []
    for k, seed in enumerate(seeds):
        p = d / f"drive{k}.mcap"
        simulate_drive(d / "world", p, DriveConfig(duration_s=duration_s, seed=seed))
        logs.append(p)
    return d / "world" / "map.osm", logs
