"""How the decision window's length trades coverage against cost: the measurement behind ``--window``'s default.

    .venv/bin/python benchmarks/bench_window.py [--nights 14] [--duration 20] [--windows 1 3 7 14] [--seed 42]
        [--work build/bench_window]

A simulated town with a stale map (known moved, deleted and added lines); each night one short drive (its own
route seed) is validated once, its evidence shifted to that night's date. For each window of the last W nights the
decision over nights (changes/window.py) is scored against the truth: map lines decided (not unobserved), changes
found, unchanged lines flagged, false new lines, and the decision's wall time. Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from mapcheck.changes.findings import night_of_ns
from mapcheck.changes.window import decide_over_nights
from mapcheck.config import Config
from mapcheck.evaluation.changes import score_findings
from mapcheck.hdmap import load_map
from mapcheck.sim.drive import DriveConfig, simulate_drive
from mapcheck.sim.stale import make_stale_map
from mapcheck.sim.synth import simulate_world
from mapcheck.validate.inputs import LogInput
from mapcheck.validate.process import LogResult
from mapcheck.validate.run import _rates, accumulate, validate

DAY_NS = 86_400 * 10**9


def nightly_results(work: Path, nights: int, duration_s: float, seed: int) -> tuple[Path, dict, list[LogResult]]:  # type: ignore[type-arg]
    """The stale map, its truth and one validated drive per night (evidence shifted to that night)."""
    if not (work / "world" / "map.osm").is_file():
        simulate_world(work / "world", seed, "grid", 400.0, (49.0, 8.4))
    logs = []
    for k in range(nights):
        p = work / f"night{k:02d}.mcap"
        if not p.is_file():
            simulate_drive(work / "world", p, DriveConfig(duration_s=duration_s, seed=seed * 100 + k, passes=2))
        logs.append(p)
    results = []
    for k, p in enumerate(logs):
        res = validate([LogInput((p,))], work / "world" / "map.osm", work / "reports" / f"n{k:02d}",
                       store=work / "store").results[0]
        results.append(replace(res, frames=[replace(f, stamp_ns=f.stamp_ns + k * DAY_NS) for f in res.frames],
                               ego_trace=res.ego_trace))
    xy = np.concatenate([r.ego_trace[:, 1:3] for r in results])
    t = np.concatenate([r.ego_trace[:, 0] + 1e6 * k for k, r in enumerate(results)])
    truth = make_stale_map(work / "world" / "map.osm", work / "stale" / "map.osm", work / "truth.json", seed,
                           near_xy_m=xy, near_t_s=t)
    return work / "stale" / "map.osm", truth, results


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--nights", type=int, default=14)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--windows", type=int, nargs="+", default=[1, 3, 7, 14])
    ap.add_argument("--seed", type=int, default=42)
    ap.add_argument("--work", type=Path, default=Path("build/bench_window"))
    args = ap.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    stale, truth, results = nightly_results(args.work, args.nights, args.duration, args.seed)
    hd = load_map(stale)
    cfg = Config.default()
    from mapcheck.grid.spec import GridSpec
    from mapcheck.model.checkpoint import default_checkpoint
    from mapcheck.model.infer import Predictor

    rates = _rates(Predictor(default_checkpoint(None)).checkpoint.meta)
    n_lines = len(hd.stop_lines)
    print(f"{args.nights} nights x one {args.duration:.0f} s drive, {n_lines} map lines, "
          f"{len(truth.get('changes', []))} changes in the stale map")
    for w in args.windows:
        last = results[-w:]
        nights = [(night_of_ns(r.frames[-1].stamp_ns), accumulate(hd, GridSpec(), [r], cfg)) for r in last]
        t0 = time.perf_counter()
        findings = decide_over_nights(nights, rates)
        wall = time.perf_counter() - t0
        s = score_findings(findings, truth)
        decided = sum(f.finding != "unobserved" for f in findings if f.stop_line_id is not None)
        print(f"window {w:2d} nights: decided {decided}/{n_lines} map lines ({100 * decided / n_lines:.0f} %); "
              f"changes found {s['found']}/{s['changes']} ({s['observed_changes']} observed); flagged "
              f"{s['false_flags']}/{s['unchanged_observed']} unchanged; false new {s['false_new']}; "
              f"decision {wall:.2f} s", flush=True)


if __name__ == "__main__":
    main()
