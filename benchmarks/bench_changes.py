"""Change detection against known truth on held-out simulated towns, or on worlds around real maps.

    .venv/bin/python benchmarks/bench_changes.py [--seeds 41 42 43 44 45] [--style irregular] [--model CKPT]
        [--work DIR] [--duration 60] [--drives 2] [--near-radius 20] [--min-passes 2] [--sim-only]
        [--from-map MAP [MAP ...]]

Per seed: a town of a style not used in training (or, with ``--from-map``, a world built around each real
Lanelet2 map: a file or a maps/<name> folder), drives with two passes, a stale map (moved / deleted / added
lines; map lines drawn as one painted line change together) whose changes lie where the drives passed at
least twice (the issue's protocol), `validate` at default settings, and a score against the truth
(mapcheck.evaluation.changes: a change of a group of map lines counts once). Prints per seed and pooled:
changes found (of those in view), unchanged lines flagged, false new lines, moved-offset error, and the
real-time factor.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from mapcheck.evaluation.changes import score_findings
from mapcheck.hdmap import map_file_of
from mapcheck.logs.replay import open_log
from mapcheck.sim.drive import DriveConfig, simulate_drive
from mapcheck.sim.from_map import simulate_world_from_map
from mapcheck.sim.stale import make_stale_map
from mapcheck.sim.synth import simulate_world
from mapcheck.validate.inputs import LogInput
from mapcheck.validate.run import validate


def ego_trace(log: Path) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) map x, y and (N,) seconds of a log's poses, one sample in 5."""
    with open_log(str(log)) as r:
        samples = list(r.iter_poses())[::5]
    xy = np.array([s.map_T_base.translation[:2] for s in samples], dtype=np.float64).reshape(-1, 2)
    t = np.array([s.stamp_ns * 1e-9 for s in samples], dtype=np.float64)
    return xy, t - (t[0] if t.shape[0] else 0.0)


def parse_args() -> argparse.Namespace:
    """The benchmark's options."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[41, 42, 43, 44, 45])
    ap.add_argument("--style", default="irregular")
    ap.add_argument("--size", type=float, default=300.0)
    ap.add_argument("--from-map", nargs="+", default=[], metavar="MAP", help="worlds around these real maps")
    ap.add_argument("--model", default=None)
    ap.add_argument("--work", default="build/bench_changes")
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--drives", type=int, default=2)
    ap.add_argument("--near-radius", type=float, default=20.0, help="a change's place is within this of a trace")
    ap.add_argument("--min-passes", type=int, default=2, help="separate passes a change's place needs")
    ap.add_argument("--sim-only", action="store_true", help="only simulate towns, drives and stale maps")
    ap.add_argument("--moved", type=int, default=None)
    ap.add_argument("--deleted", type=int, default=None)
    ap.add_argument("--added", type=int, default=None)
    return ap.parse_args()


def cases(args: argparse.Namespace) -> list[tuple[str, Path, int, Callable[[Path], object]]]:
    """(label, folder, seed, make world) per benchmark case: towns, or each map x seed."""
    work = Path(args.work)
    out: list[tuple[str, Path, int, Callable[[Path], object]]] = []
    for m in args.from_map:
        name = Path(m).stem if Path(m).is_file() else Path(m).name
        map_file_of(m)  # fails early on a bad path
        for seed in args.seeds:
            out.append((f"{name} seed {seed}", work / f"{name}_{seed}", seed, _from_map(m, seed)))
    if not args.from_map:
        for seed in args.seeds:
            out.append((f"seed {seed}", work / f"{args.style}_{seed}", seed, _town(args.style, args.size, seed)))
    return out


def _from_map(m: str, seed: int) -> Callable[[Path], object]:
    return lambda d: simulate_world_from_map(m, d, seed)


def _town(style: str, size: float, seed: int) -> Callable[[Path], object]:
    return lambda d: simulate_world(d, seed, style, size, (49.0, 8.4))


def prepare(
    d: Path, seed: int, make_world: Callable[[Path], object], args: argparse.Namespace
) -> tuple[list[LogInput], dict[str, Any]]:
    """World and drives (kept when present), and a fresh stale map with its truth."""
    if not (d / "world" / "map.osm").is_file():
        make_world(d / "world")
    logs = []
    trace_xy, trace_t = [], []
    for k in range(args.drives):
        p = d / f"drive{k}.mcap"
        if not p.is_file():
            simulate_drive(d / "world", p, DriveConfig(duration_s=args.duration, seed=seed * 10 + k, passes=2))
        logs.append(LogInput((p,)))
        xy, t = ego_trace(p)
        trace_xy.append(xy)
        trace_t.append(t + 1e6 * k)  # drives count as separate passes
    # The protocol: changes at places the fleet passed at least twice (within near_radius_m).
    truth = make_stale_map(
        d / "world" / "map.osm",
        d / "stale" / "map.osm",
        d / "truth.json",
        seed,
        moved=args.moved,
        deleted=args.deleted,
        added=args.added,
        near_xy_m=np.concatenate(trace_xy),
        near_t_s=np.concatenate(trace_t),
        near_radius_m=args.near_radius,
        min_passes=args.min_passes,
    )
    return logs, truth


POOLED_KEYS = ("changes", "found", "target_changes", "target_found", "observed_changes", "unchanged_observed")


def run_case(
    label: str, d: Path, logs: list[LogInput], truth: dict[str, Any], args: argparse.Namespace, pooled: dict[str, Any]
) -> None:
    """Validate on the stale map, score, print the case and add it to ``pooled``."""
    t0 = time.perf_counter()
    res = validate(logs, d / "stale" / "map.osm", d / "report", args.model, store=d / "store")
    wall = time.perf_counter() - t0
    s = score_findings(res.findings, truth)
    timing = json.loads((d / "report" / "timing.json").read_text())
    for k in (*POOLED_KEYS, "false_flags", "false_new"):
        pooled[k] += s[k]
    errs = [r["offset_error_m"] for r in s["rows"] if "offset_error_m" in r]
    pooled["offset_errors"] += errs
    groups = sum(1 for r in s["change_rows"] if len(r["stop_line_ids"]) > 1)
    print(
        f"{label}: found {s['found']}/{s['changes']} changes ({s['observed_changes']} observed"
        + (f"; {groups} of several map lines, {s['map_line_changes']} map lines" if groups else "")
        + f"); flagged {s['false_flags']}/{s['unchanged_observed']} observed unchanged; false new {s['false_new']}; "
        f"offset errors {errs}; validate {wall:.1f} s, realtime factor {timing['realtime_factor']}",
        flush=True,
    )
    for r in s["rows"]:
        print("   ", r)


def print_pooled(pooled: dict[str, Any]) -> None:
    """The pooled figures."""
    errs = pooled.pop("offset_errors")
    print("pooled:", json.dumps(pooled))
    if pooled["observed_changes"]:
        print(
            f"found rate (observed changes) {pooled['found'] / pooled['observed_changes']:.3f}; "
            f"found rate (all) {pooled['found'] / max(pooled['changes'], 1):.3f}"
        )
    if pooled["target_changes"]:
        print(
            f"found rate (target changes: moved >= 1 m, deleted, added) "
            f"{pooled['target_found'] / pooled['target_changes']:.3f}"
        )
    if pooled["unchanged_observed"]:
        print(f"false-flag rate {pooled['false_flags'] / pooled['unchanged_observed']:.3f}")
    if errs:
        print(f"moved offset error: max {max(errs):.2f} m, mean {sum(errs) / len(errs):.2f} m")


def main() -> None:
    """Run the benchmark."""
    args = parse_args()
    pooled: dict[str, Any] = {k: 0 for k in (*POOLED_KEYS, "false_flags", "false_new")}
    pooled["offset_errors"] = []
    for label, d, seed, make_world in cases(args):
        logs, truth = prepare(d, seed, make_world, args)
        if args.sim_only:
            print(f"{label}: simulated ({len(logs)} drives, {len(truth.get('changes', []))} changes)", flush=True)
            continue
        run_case(label, d, logs, truth, args, pooled)
    print_pooled(pooled)


if __name__ == "__main__":
    main()
