"""Replay benchmarks: PointCloud2 decode time per sweep and replay throughput of a written 10 Hz log.

Run: .venv/bin/python benchmarks/bench_replay.py [--seconds 10] [--format mcap]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from mapcheck.geo import SE2, SE3
from mapcheck.logs.msgs import typestore
from mapcheck.logs.pointcloud import decode_pointcloud2, encode_pointcloud2
from mapcheck.logs.replay import open_log
from mapcheck.logs.types import LidarSweep, PoseSample
from mapcheck.logs.writer import LogWriter

NS = 1_000_000_000


def make_sweep(n: int, stamp_ns: int = 0, seed: int = 0) -> LidarSweep:
    rng = np.random.default_rng(seed)
    pts = rng.normal(scale=20.0, size=(n, 3)).astype(np.float32)
    pts[rng.random(n) < 0.05] = np.nan  # dropouts, as real drivers publish them
    return LidarSweep(stamp_ns, "lidar", pts, rng.uniform(0, 255, n).astype(np.float32),
                      (np.arange(n) % 32).astype(np.int64))


def bench_decode(n: int, repeats: int) -> float:
    store = typestore()
    t = store.types
    header = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id="lidar")
    raw = store.serialize_cdr(encode_pointcloud2(make_sweep(n), store, header), "sensor_msgs/msg/PointCloud2")
    best = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        msg = store.deserialize_cdr(raw, "sensor_msgs/msg/PointCloud2")
        decode_pointcloud2(msg)
        best.append(time.perf_counter() - t0)
    return float(np.median(best)) * 1e3


def bench_replay(seconds: float, n_points: int, fmt: str) -> tuple[float, float, int]:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"bench.{ {'mcap': 'mcap', 'sqlite3': 'db3', 'ros1': 'bag'}[fmt] }"
        sweep = make_sweep(n_points)
        n = int(seconds * 10)
        with LogWriter(path, fmt) as w:
            w.write_static_tf(0, "base_link", "lidar", SE3.from_se2(SE2(1.0, 0, 0), 1.8))
            for k in range(n):
                t = NS + k * NS // 10
                for j in range(5):  # 50 Hz odometry
                    tp = t + j * NS // 50
                    w.write_pose(PoseSample(tp, SE3.from_se2(SE2(10.0 * (tp - NS) / NS, 0, 0))))
                w.write_lidar(LidarSweep(t, "lidar", sweep.points_sensor, sweep.intensity, sweep.ring))
        t0 = time.perf_counter()
        with open_log(path) as r:
            frames = sum(1 for _ in r.frames())
        wall = time.perf_counter() - t0
        return seconds / wall, wall, frames


def bench_luminar() -> str | None:
    """Decode time of the real Luminar sweeps in ../shared/realdata (or $MAPCHECK_REALDATA), when present."""
    import os

    root = Path(os.environ.get("MAPCHECK_REALDATA", Path(__file__).resolve().parents[1].parent / "shared" / "realdata"))
    bag = root / "logs" / "embag_test.bag"
    if not bag.is_file():
        return None
    with open_log(bag) as r:
        times, counts = [], []
        for _ in range(5):
            t0 = time.perf_counter()
            counts = [s.n_points for s in r.sweeps()]
            times.append((time.perf_counter() - t0) / max(1, len(counts)))
    return f"decode real Luminar sweeps (embag_test.bag, ~{int(np.mean(counts))} points, ROS 1): " \
           f"{np.median(times) * 1e3:.2f} ms per sweep incl. reading"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--format", default="mcap", choices=["mcap", "sqlite3", "ros1"])
    args = ap.parse_args()
    for n in (30_000, 230_000):
        print(f"decode {n:>7} points: {bench_decode(n, 20):7.2f} ms per sweep (deserialize + decode, median of 20)")
    lum = bench_luminar()
    if lum:
        print(lum)
    for n in (30_000, 230_000):
        rt, wall, frames = bench_replay(args.seconds, n, args.format)
        print(f"replay {args.format} {args.seconds:g} s 10 Hz log, {n} points/sweep + 50 Hz odometry: "
              f"{frames} frames in {wall:.2f} s = {rt:.1f}x real time")


if __name__ == "__main__":
    main()
