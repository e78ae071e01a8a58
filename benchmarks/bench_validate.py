"""Whole validate pipeline: real-time factor, time per stage and peak memory on simulated logs.

    .venv/bin/python benchmarks/bench_validate.py [--duration 60] [--model CKPT] [--work DIR]

Simulates a 400 m grid town, a stale map and one drive (32 beams, 10 Hz), then times `validate` at default
settings (no cache). Prints log seconds per wall second and the peak RSS of the process.
"""

from __future__ import annotations

import argparse
import json
import resource
import tempfile
import time
from pathlib import Path

from mapcheck.sim.drive import DriveConfig, simulate_drive
from mapcheck.sim.stale import make_stale_map
from mapcheck.sim.synth import simulate_world
from mapcheck.validate.inputs import LogInput
from mapcheck.validate.run import validate


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--model", default=None)
    ap.add_argument("--work", default=None)
    args = ap.parse_args()
    work = Path(args.work or tempfile.mkdtemp(prefix="bench_validate_"))
    world = work / "world"
    if not (world / "map.osm").is_file():
        simulate_world(world, 3, "grid", 400.0, (49.0, 8.4))
    stale = work / "stale.osm"
    make_stale_map(world / "map.osm", stale, work / "truth.json", 3)
    log = work / f"drive_{args.duration:.0f}s.mcap"
    if not log.is_file():
        t0 = time.perf_counter()
        simulate_drive(world, log, DriveConfig(duration_s=args.duration, seed=9, passes=2))
        print(f"simulated {args.duration:.0f} s in {time.perf_counter() - t0:.1f} s")
    t0 = time.perf_counter()
    res = validate([LogInput((log,))], stale, work / "report", args.model, store=work / f"store_{time.time_ns()}")
    wall = time.perf_counter() - t0
    timing = json.loads((work / "report" / "timing.json").read_text())
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"log {args.duration:.0f} s, validate wall {wall:.1f} s -> {args.duration / wall:.1f}x real time")
    print("stages (s):", json.dumps(timing["stages_s"]))
    print(f"peak RSS {peak_mb:.0f} MB; findings: {res.summary['counts']}")


if __name__ == "__main__":
    main()
