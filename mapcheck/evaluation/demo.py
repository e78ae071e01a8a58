"""``mapcheck demo``: the embedded default job — simulate a town, a stale map and drives, then validate.

Everything is seeded: the same version gives the same town, logs, stale map and report.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mapcheck.config import Config
from mapcheck.evaluation.changes import score_findings
from mapcheck.validate.inputs import LogInput
from mapcheck.validate.run import ValidateResult, validate


@dataclass(frozen=True)
class DemoSettings:
    """The demo's town, stale-map changes and drives."""

    seed: int = 7
    style: str = "grid"
    size_m: float = 300.0
    moved: int = 2
    deleted: int = 1
    added: int = 1
    drives: int = 2
    duration_s: float = 60.0
    passes: int = 2
    from_map: str = ""  # a Lanelet2 map (file or maps/<name> folder): the demo's world is built around it


def run_demo(
    out_dir: str | Path,
    work_dir: str | Path,
    settings: DemoSettings | None = None,
    model: str | Path | None = None,
    say: Callable[[str], None] = print,
    config: Config | None = None,
) -> tuple[ValidateResult, dict[str, Any]]:
    """Simulate, validate, and score against the truth; returns the validate result and the score."""
    from mapcheck.sim.drive import DriveConfig, simulate_drive
    from mapcheck.sim.from_map import simulate_world_from_map
    from mapcheck.sim.stale import make_stale_map
    from mapcheck.sim.synth import simulate_world

    s = settings or DemoSettings()
    work = Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    world_dir = work / "world"
    if s.from_map:
        world = simulate_world_from_map(s.from_map, world_dir, s.seed, config)
        what = f"world around {Path(s.from_map).name}"
    else:
        world = simulate_world(world_dir, s.seed, s.style, s.size_m, (49.0, 8.4))
        what = f"town: {s.style}, {s.size_m:.0f} m"
    say(
        f"{what}, {len(world.intersections)} intersections, "
        f"{len(world.stop_lines_truth)} stop lines  ({time.perf_counter() - t0:.1f} s)"
    )
    logs = []
    traces = []
    for k in range(s.drives):
        path = work / f"drive{k}.mcap"
        t1 = time.perf_counter()
        summary = simulate_drive(
            world_dir, path, DriveConfig(duration_s=s.duration_s, seed=s.seed * 100 + k, passes=s.passes)
        )
        traces.append(summary.ego_trace[:, 1:3])
        say(f"drive {k}: {s.duration_s:.0f} s simulated in {time.perf_counter() - t1:.1f} s -> {path.name}")
        logs.append(LogInput((path,)))
    # The changes go where the fleet drove: a stop line or approach within 30 m of a drive's trace.
    stale = work / "stale" / "map.osm"
    truth_path = work / "stale" / "truth.json"
    truth = make_stale_map(
        world_dir / "map.osm",
        stale,
        truth_path,
        s.seed,
        moved=s.moved,
        deleted=s.deleted,
        added=s.added,
        near_xy_m=np.concatenate(traces),
        near_radius_m=20.0,
    )
    c = truth["counts"]
    say(f"stale map: {c['moved']} moved, {c['deleted']} deleted, {c['added']} added  -> {stale}")
    t2 = time.perf_counter()
    res = validate(logs, stale, out_dir, model, config, store=work / "store")
    say(f"validate: {len(logs)} logs in {time.perf_counter() - t2:.1f} s")
    score = score_findings(res.findings, truth)
    (Path(out_dir) / "demo_score.json").write_text(json.dumps(score, indent=1) + "\n", encoding="utf-8")
    return res, score


def score_table(score: dict[str, Any]) -> str:
    """How the findings compare with the truth, as text."""
    lines = [f"{'truth change':<13} {'stop line':>10} {'expected':<9} {'mapcheck says':<14} note"]
    for r in score["rows"]:
        note = ""
        if "offset_error_m" in r:
            note = f"position error {r['offset_error_m']:.2f} m"
        elif "position_error_m" in r:
            note = f"position error {r['position_error_m']:.2f} m"
        mark = "ok" if r["found"] else "--"
        lines.append(f"{r['change']:<13} {r['stop_line_id']:>10} {r['expected']:<9} {r['finding']:<14} {mark} {note}")
    fr = score["found_rate"]
    lines.append(
        f"found {score['found']}/{score['changes']} changes"
        + (f" ({100 * fr:.0f}%)" if fr is not None else "")
        + f"; unchanged lines flagged: {score['false_flags']}/{score['unchanged_observed']} observed; "
        f"false new lines: {score['false_new']}"
    )
    return "\n".join(lines)
