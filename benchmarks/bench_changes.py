"""Change detection against known truth on held-out simulated towns.

    .venv/bin/python benchmarks/bench_changes.py [--seeds 41 42 43 44 45] [--style irregular] [--model CKPT]
        [--work DIR] [--duration 60] [--drives 2]

Per seed: a town of a style not used in training, a stale map (moved / deleted / added lines), drives with two
passes, `validate` at default settings, and a score against the truth (mapcheck.changes.score). Prints per seed
and pooled: changes found, unchanged lines flagged, moved-offset error, and the real-time factor.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from mapcheck.changes.score import score_findings
from mapcheck.pipeline import LogInput
from mapcheck.sim.drive import DriveConfig, simulate_drive
from mapcheck.sim.stale import make_stale_map
from mapcheck.sim.synth import simulate_world
from mapcheck.validate import validate


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[41, 42, 43, 44, 45])
    ap.add_argument("--style", default="irregular")
    ap.add_argument("--size", type=float, default=300.0)
    ap.add_argument("--model", default=None)
    ap.add_argument("--work", default="build/bench_changes")
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--drives", type=int, default=2)
    args = ap.parse_args()
    work = Path(args.work)
    pooled = {
        "changes": 0,
        "found": 0,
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
        truth = make_stale_map(d / "world" / "map.osm", d / "stale" / "map.osm", d / "truth.json", seed)
        logs = []
        for k in range(args.drives):
            p = d / f"drive{k}.mcap"
            if not p.is_file():
                simulate_drive(d / "world", p, DriveConfig(duration_s=args.duration, seed=seed * 10 + k, passes=2))
            logs.append(LogInput((p,)))
        t0 = time.perf_counter()
        res = validate(logs, d / "stale" / "map.osm", d / "report", args.model, cache_dir=d / "cache")
        wall = time.perf_counter() - t0
        s = score_findings(res.findings, truth)
        timing = json.loads((d / "report" / "timing.json").read_text())
        obs = [r for r in s["rows"] if r.get("observed") is not False]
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
    if pooled["unchanged_observed"]:
        print(f"false-flag rate {pooled['false_flags'] / pooled['unchanged_observed']:.3f}")
    if errs:
        print(f"moved offset error: max {max(errs):.2f} m, mean {sum(errs) / len(errs):.2f} m")


if __name__ == "__main__":
    main()
