"""Fleet-scale figures: worker speed-up, per-log scheduling and store overhead, store size, and the decision step.

    .venv/bin/python benchmarks/bench_fleet.py [--logs 4] [--duration 30] [--decide-logs 10000]
        [--frames-per-log 60] [--decide-nights 1] [--work build/bench_fleet] [--skip-speedup]

1. Speed-up: `validate` of ``--logs`` simulated drives on Dask clusters of 1 and 2 one-core workers (one torch
   thread, no replay process, no inference thread; fresh stores), and beside them the in-process run (both cores)
   and ``--workers 2``.
2. Overhead per log: a trivial Dask task's round trip on a local cluster, and writing + reading back one log's
   evidence in the store.
3. Store size per log hour, from the entries of step 1.
4. The decision step (accumulate + decide) over ``--decide-logs`` logs of synthetic evidence on a simulated
   town: wall time and peak memory (ru_maxrss). Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import resource
import shutil
import time
from pathlib import Path

import numpy as np

from mapcheck.changes import DetectionRates, FrameDetections
from mapcheck.config import Config
from mapcheck.detect.segments import Segment
from mapcheck.geo import SE2
from mapcheck.grid.spec import GridSpec
from mapcheck.hdmap import load_map
from mapcheck.sim.drive import DriveConfig, simulate_drive
from mapcheck.sim.synth import simulate_world
from mapcheck.validate.inputs import LogInput
from mapcheck.validate.process import LogResult
from mapcheck.validate.resultdoc import result_doc
from mapcheck.validate.run import run_decisions, validate, window_decisions
from mapcheck.validate.store import EvidenceStore


def _town(work: Path, n_logs: int, duration_s: float) -> tuple[Path, list[Path]]:
    if not (work / "world" / "map.osm").is_file():
        simulate_world(work / "world", 21, "grid", 400.0, (49.0, 8.4))
    logs = []
    for k in range(n_logs):
        p = work / f"drive{k}.mcap"
        if not p.is_file():
            simulate_drive(work / "world", p, DriveConfig(duration_s=duration_s, seed=100 + k))
        logs.append(p)
    return work / "world" / "map.osm", logs


def _one_core(cfg: Config) -> Config:
    d = cfg.values
    return Config({**d, "model": {**d["model"], "threads": 1}, "logs": {**d["logs"], "prefetch": False},
                   "validate": {**d["validate"], "overlap_inference": False}})


def speedup(work: Path, map_path: Path, logs: list[Path]) -> None:
    """Dask workers of one core each, 1 -> 2 (a cluster started beforehand), and the in-process run beside."""
    from mapcheck.validate.cluster import local_cluster

    inputs = [LogInput((p,)) for p in logs]
    walls = {}
    for workers in (1, 2):
        store = work / f"store_w{workers}"
        shutil.rmtree(store, ignore_errors=True)
        with local_cluster(workers) as cluster:
            t0 = time.perf_counter()
            validate(inputs, map_path, work / f"report_w{workers}", store=store, config=_one_core(Config.default()),
                     scheduler=cluster.scheduler_address)
            walls[workers] = time.perf_counter() - t0
    shutil.rmtree(work / "store_serial", ignore_errors=True)
    t0 = time.perf_counter()
    validate(inputs, map_path, work / "report_serial", store=work / "store_serial")
    serial = time.perf_counter() - t0
    shutil.rmtree(work / "store_local2", ignore_errors=True)
    t0 = time.perf_counter()
    validate(inputs, map_path, work / "report_local2", store=work / "store_local2", workers=2)
    local2 = time.perf_counter() - t0
    print(f"validate {len(logs)} logs on one-core Dask workers: 1 worker {walls[1]:.1f} s, 2 workers {walls[2]:.1f} s, "
          f"speed-up {walls[1] / walls[2]:.2f}x")
    print(f"in process (--workers 1, both cores: replay process + inference thread) {serial:.1f} s; --workers 2 "
          f"(local cluster, started in the run) {local2:.1f} s: {serial / local2:.2f}x")
    entries = list(EvidenceStore(work / "store_w1").entries())
    size = sum(e.size_bytes for e in entries)
    snaps = sum(f.stat().st_size for f in (work / "store_w1" / "snapshots").rglob("*.png"))
    hours = sum(e.duration_s for e in entries) / 3600
    print(f"store: {len(entries)} logs, {hours * 60:.1f} min of log, evidence {size / 1e6:.2f} MB + snapshots "
          f"{snaps / 1e6:.2f} MB = {size / 1e6 / hours:.1f} + {snaps / 1e6 / hours:.0f} MB per log hour")


def overhead(work: Path) -> None:
    from distributed import Client

    from mapcheck.validate.cluster import local_cluster

    with local_cluster(2) as cluster, Client(cluster) as client:  # type: ignore[no-untyped-call]
        client.submit(int, 0).result()
        n = 50
        t0 = time.perf_counter()
        futs = [client.submit(int, k, pure=False) for k in range(n)]
        client.gather(futs)
        per_task = (time.perf_counter() - t0) / n
    rng = np.random.default_rng(0)
    res = _synthetic(rng, "x.mcap", 60, np.zeros((0, 2, 2)))
    st = EvidenceStore(work / "overhead_store")
    t0 = time.perf_counter()
    for k in range(20):
        st.write(f"k{k:02d}", result_doc(res), {})
        st.read(f"k{k:02d}")
    per_log = (time.perf_counter() - t0) / 20
    print(f"overhead per log: Dask task round trip {per_task * 1e3:.1f} ms, store write + read {per_log * 1e3:.1f} ms "
          f"(60 frames)")


def _synthetic(rng: np.random.Generator, name: str, n_frames: int, lines: np.ndarray, night: int = 0) -> LogResult:
    """A log's evidence: the ego at random places, detections of the map lines within 40 m (jittered).

    ``night``: the log's frames are that many days after the first night.
    """
    frames = []
    for k in range(n_frames):
        pose = SE2(float(rng.uniform(-150, 150)), float(rng.uniform(-150, 150)), float(rng.uniform(-3.1, 3.1)))
        near = lines[np.hypot(*(lines.mean(axis=1) - [pose.x_m, pose.y_m]).T) < 40.0] if len(lines) else lines
        dets = tuple(Segment(seg[0] + rng.normal(0, 0.05, 2), seg[1] + rng.normal(0, 0.05, 2), frame="map",
                             score=0.9) for seg in near if rng.random() < 0.9)
        frames.append(FrameDetections(name, 1_000_000_000 * (k + 1) + night * 86_400 * 10**9, pose, dets))
    trace = np.zeros((0, 3))
    return LogResult(name, f"{hash(name) & 0xFFFFFFFF:064x}", frames, log_duration_s=float(n_frames), ego_trace=trace)


def decide_step(map_path: Path, n_logs: int, n_frames: int, nights: int = 1) -> None:
    """accumulate + decide over the logs; with ``nights`` > 1 the logs are spread over that many nights and the
    decision is the window's (validate's default --window), night by night."""
    hd = load_map(map_path)
    lines = np.array([sl.xy_m[[0, -1]] for sl in hd.stop_line_list()])
    rng = np.random.default_rng(1)
    t0 = time.perf_counter()
    results = [_synthetic(rng, f"log{k:05d}.mcap", n_frames, lines, k * nights // n_logs) for k in range(n_logs)]
    t_make = time.perf_counter() - t0
    evidence_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    t0 = time.perf_counter()
    if nights > 1:
        tonight = [r for k, r in enumerate(results) if k * nights // n_logs == nights - 1]
        earlier = [r for k, r in enumerate(results) if k * nights // n_logs < nights - 1]
        findings = window_decisions(hd, GridSpec(), tonight, earlier, Config.default(), DetectionRates())[0]
    else:
        findings = run_decisions(hd, GridSpec(), results, Config.default(), DetectionRates())
    wall = time.perf_counter() - t0
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"decision step: {n_logs} logs x {n_frames} frames over {nights} night(s) ({len(lines)} map lines): "
          f"{wall:.1f} s, "
          f"{len(findings)} findings; peak RSS {peak_mb:.0f} MB ({evidence_mb:.0f} MB with the evidence built, "
          f"in {t_make:.1f} s)")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--logs", type=int, default=4)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--decide-logs", type=int, default=10_000)
    ap.add_argument("--frames-per-log", type=int, default=60)
    ap.add_argument("--work", type=Path, default=Path("build/bench_fleet"))
    ap.add_argument("--decide-nights", type=int, default=1, help="spread the logs over this many nights (window)")
    ap.add_argument("--skip-speedup", action="store_true")
    args = ap.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    map_path, logs = _town(args.work, args.logs, args.duration)
    if not args.skip_speedup:
        speedup(args.work, map_path, logs)
    overhead(args.work)
    decide_step(map_path, args.decide_logs, args.frames_per_log, args.decide_nights)


if __name__ == "__main__":
    main()
