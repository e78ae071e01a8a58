"""Simulated seconds per wall second of `mapcheck simulate drive` for 32, 64 and 128 lidar beams (or lidar profiles).

Usage: .venv/bin/python benchmarks/bench_sim.py [--world DIR] [--duration S] [--beams 32 64 128] [--seed N]
       [--lidar PROFILE ...]   (LIDAR_PROFILES names, e.g. even-32 vlp32c; replaces --beams)
Without --world a synthetic town (grid, 500 m, seed 1) is generated into a temp folder first.
Prints one line per beam count: wall and CPU time with simulated seconds per wall / CPU second (on a shared
machine the CPU figure is what an idle machine's wall figure would be), messages, points per sweep, log size.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from rosbags.highlevel import AnyReader

from mapcheck.logs.msgs import SIM_TOPICS
from mapcheck.sim.drive import DriveConfig, simulate_drive


def points_per_sweep(log: Path) -> float:
    n, total = 0, 0
    with AnyReader([log]) as reader:
        conns = [c for c in reader.connections if c.topic == SIM_TOPICS["lidar"][0]]
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            total += msg.width * msg.height
            n += 1
    return total / max(n, 1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--world", type=Path, default=None)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--beams", type=int, nargs="+", default=[32, 64, 128])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--size", type=float, default=500.0, help="town size when generating a world")
    ap.add_argument("--lidar", nargs="+", default=None, help="lidar profiles to run instead of --beams")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        world = args.world
        if world is None:
            from mapcheck.sim.synth import simulate_world

            world = Path(tmp) / "world"
            simulate_world(world, seed=1, style="grid", size_m=args.size)
        print(f"world {world}, {args.duration:g} simulated s per run, seed {args.seed}")
        runs = [(f"beams {b:3d}", DriveConfig(duration_s=args.duration, seed=args.seed, beams=b)) for b in args.beams]
        if args.lidar:
            runs = [(f"{p:>15}", DriveConfig(duration_s=args.duration, seed=args.seed, lidar_profile=p))
                    for p in args.lidar]
        for k, (label, cfg) in enumerate(runs):
            out = Path(tmp) / f"drive_{k}.mcap"
            t0, c0 = time.perf_counter(), time.process_time()
            s = simulate_drive(world, out, cfg)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            pts = points_per_sweep(out)
            print(
                f"{label}: wall {wall:6.1f} s  sim/wall {args.duration / wall:5.2f}  "
                f"cpu {cpu:6.1f} s  sim/cpu {args.duration / cpu:5.2f}  "
                f"messages {sum(s.messages.values()):6d}  points/sweep {pts:8.0f}  "
                f"log {out.stat().st_size / 1e6:6.1f} MB  distance {s.distance_m:5.0f} m"
            )


if __name__ == "__main__":
    main()
