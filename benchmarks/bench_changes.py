"""Change detection against known truth on held-out simulated towns.

    .venv/bin/python benchmarks/bench_changes.py [--seeds 41 42 43 44 45] [--style irregular] [--model CKPT]
        [--work DIR] [--duration 60] [--drives 2] [--near-radius 20] [--min-passes 2] [--sim-only]

Per seed: a town of a style not used in training, drives with two passes, a stale map (moved / deleted /
added lines) whose changes lie where the drives passed at least twice (the issue's protocol), `validate` at
default settings, and a score against the truth (mapcheck.evaluation.changes). Prints per seed
and pooled: changes found, unchanged lines flagged, moved-offset error, and the real-time factor.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from mapcheck.evaluation.changes import score_findings
from mapcheck.logs.replay import open_log
from mapcheck.sim.drive import DriveConfig, simulate_drive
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


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[41, 42, 43, 44, 45])
    ap.add_argument("--style", default="irregular")
    ap.add_argument("--size", type=float, default=300.0)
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
    args = ap.parse_args()
    work = Path(args.work)
    pooled = {
        "changes": 0,
        "found": 0,
        "target_changes": 0,
        "target_found": 0,
        "observed_changes": 0,
        "unchanged_observed": 0,
        "false_flags": 0,
        "false_new": 0,
        "offset_errors": [],
    }
    for seed in args.seeds:
        d = work / f"{args.style}_{seed}"
        if not (d / "world" / "map.osm").is_file():
            simulate_world(d / "world", seed, args.style, args.size, (49.0, 8.4))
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
            d / "world" / "map.osm", d / "stale" / "map.osm", d / "truth.json", seed,
            moved=args.moved, deleted=args.deleted, added=args.added,
            near_xy_m=np.concatenate(trace_xy), near_t_s=np.concatenate(trace_t),
            near_radius_m=args.near_radius, min_passes=args.min_passes,
        )
        if args.sim_only:
            print(f"seed {seed}: simulated ({len(logs)} drives, {len(truth.get('changes', []))} changes)", flush=True)
            continue
        t0 = time.perf_counter()
        res = validate(logs, d / "stale" / "map.osm", d / "report", args.model, store=d / "store")
        wall = time.perf_counter() - t0
        s = score_findings(res.findings, truth)
        timing = json.loads((d / "report" / "timing.json").read_text())
        obs = [r for r in s["rows"] if r.get("observed") is not False]
        pooled["target_changes"] += s["target_changes"]
        pooled["target_found"] += s["target_found"]
        pooled["changes"] += s["changes"]
        pooled["found"] += s["found"]
        pooled["observed_changes"] += len(obs)
        pooled["unchanged_observed"] += s["unchanged_observed"]
        pooled["false_flags"] += s["false_flags"]
        pooled["false_new"] += s["false_new"]
        pooled["offset_errors"] += [r["offset_error_m"] for r in s["rows"] if "offset_error_m" in r]
        print(
            f"seed {seed}: found {s['found']}/{s['changes']} changes ({len(obs)} observed); "
            f"flagged {s['false_flags']}/{s['unchanged_observed']} observed unchanged; false new {s['false_new']}; "
            f"offset errors {[r.get('offset_error_m') for r in s['rows'] if 'offset_error_m' in r]}; "
            f"validate {wall:.1f} s, realtime factor {timing['realtime_factor']}"
        )
        for r in s["rows"]:
            print("   ", r)
    errs = pooled.pop("offset_errors")
    print("pooled:", json.dumps(pooled))
    if pooled["observed_changes"]:
        print(
            f"found rate (observed changes) {pooled['found'] / pooled['observed_changes']:.3f}; "
            f"found rate (all) {pooled['found'] / max(pooled['changes'], 1):.3f}"
        )
    if pooled["target_changes"]:
        print(f"found rate (target changes: moved >= 1 m, deleted, added) "
              f"{pooled['target_found'] / pooled['target_changes']:.3f}")
    if pooled["unchanged_observed"]:
        print(f"false-flag rate {pooled['false_flags'] / pooled['unchanged_observed']:.3f}")
    if errs:
        print(f"moved offset error: max {max(errs):.2f} m, mean {sum(errs) / len(errs):.2f} m")


if __name__ == "__main__":
    main()
