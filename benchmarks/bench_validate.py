"""Whole validate command: real-time factors with and without a camera, and the ratio to the logs' decode cost.

    .venv/bin/python benchmarks/bench_validate.py [--duration 60] [--camera-hz 0 2] [--model CKPT] [--work DIR]
        [--runs 1]

Simulates a 400 m grid town, a stale map and one drive with the calibrated VLP-32C (10 Hz) twice: without a
camera (with the ready-made ground layers, as the simulator's default logs) and with one 10 Hz front camera and
no ready-made layers (as a real log). For each it times (medians of ``--runs``):
- decode: read and deserialize every message of the log with rosbags (the floor a replay cannot go under);
- the whole ``mapcheck validate`` command as a process (start-up, model load, replay, fusion, inference,
  decisions, report; a fresh store each run), once per ``[logs] camera_hz`` for the camera log;
- its processing time (timing.json, per-log stages) and the peak RSS of the process.
Prints log seconds per wall second and the command's ratio to the decode time. Asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from mapcheck.sim.drive import DriveConfig, simulate_drive
from mapcheck.sim.stale import make_stale_map
from mapcheck.sim.synth import simulate_world


def decode_s(log: Path) -> float:
    """Seconds to read and deserialize every message of ``log`` with rosbags."""
    from rosbags.highlevel import AnyReader

    t0 = time.perf_counter()
    with AnyReader([log]) as reader:
        for conn, _, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)
    return time.perf_counter() - t0


def validate_cmd(log: Path, stale: Path, work: Path, camera_hz: float, model: str | None) -> tuple[float, dict]:  # type: ignore[type-arg]
    """(wall s, timing.json) of one whole ``mapcheck validate`` process."""
    cfg = work / f"camera_hz_{camera_hz:g}.toml"
    cfg.write_text(f"[logs]\ncamera_hz = {camera_hz}\n")
    out = work / "report" / f"r{time.time_ns()}"
    argv = [sys.executable, "-c", "import sys; from mapcheck.cli import main; sys.exit(main(sys.argv[1:]))",
            "validate", str(log), "--map", str(stale), "--out", str(out), "--store", str(work / f"s{time.time_ns()}"),
            "--config", str(cfg), "--window", "0", "--quiet"]
    if model:
        argv += ["--model", model]
    t0 = time.perf_counter()
    subprocess.run(argv, check=False, stdout=subprocess.DEVNULL, env={**os.environ})
    wall = time.perf_counter() - t0
    return wall, json.loads((out / "timing.json").read_text())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--camera-hz", type=float, nargs="+", default=[0.0, 2.0])
    ap.add_argument("--model", default=None)
    ap.add_argument("--work", default=None)
    ap.add_argument("--runs", type=int, default=1)
    args = ap.parse_args()
    work = Path(args.work or tempfile.mkdtemp(prefix="bench_validate_"))
    world = work / "world"
    if not (world / "map.osm").is_file():
        simulate_world(world, 3, "grid", 400.0, (49.0, 8.4))
    stale = work / "stale.osm"
    make_stale_map(world / "map.osm", stale, work / "truth.json", 3)
    logs = {}
    for name, extra in (("lidar + ready-made layers", {}),
                        ("lidar + front camera", {"camera_images": "front", "ground_layers": False})):
        log = work / f"drive_{args.duration:.0f}s_{'cam' if extra else 'layers'}.mcap"
        if not log.is_file():
            simulate_drive(world, log, DriveConfig(duration_s=args.duration, seed=9, passes=2,
                                                   lidar_profile="vlp32c", **extra))  # type: ignore[arg-type]
        logs[name] = log
    for name, log in logs.items():
        dec = statistics.median(decode_s(log) for _ in range(args.runs))
        for hz in args.camera_hz if "camera" in name else [0.0]:
            runs = [validate_cmd(log, stale, work, hz, args.model) for _ in range(args.runs)]
            wall = statistics.median(w for w, _ in runs)
            proc = statistics.median(t["stages_s"]["total"] for _, t in runs)
            rate = f", camera_hz {hz:g}" if "camera" in name else ""
            print(f"{name}{rate}: {args.duration:.0f} s log ({log.stat().st_size / 1e6:.0f} MB), decode {dec:.2f} s; "
                  f"validate command {wall:.1f} s = {args.duration / wall:.1f}x real time, {wall / dec:.1f}x decode; "
                  f"processing {proc:.1f} s = {args.duration / proc:.1f}x real time", flush=True)
            print("   stages (s):", json.dumps(runs[0][1]["stages_s"]))
    peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    print(f"peak RSS of a validate process {peak_mb:.0f} MB")


if __name__ == "__main__":
    main()
