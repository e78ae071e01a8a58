"""Tiny seeded drive logs written through LogWriter for the replay tests."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np

from mapcheck.geo import SE2, SE3
from mapcheck.logs.msgs import SIM_TOPICS
from mapcheck.logs.types import GnssFix, GroundLayer, LidarSweep, PoseSample, TrackedObjects
from mapcheck.logs.writer import LogWriter

NS = 1_000_000_000
DT_NS = 100_000_000  # 10 Hz
T0_NS = 1_700_000_000 * NS
SPEED_MPS = 5.0


def sweep(stamp_ns: int, n: int = 200, seed: int = 0, frame_id: str = "lidar") -> LidarSweep:
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-20, 20, size=(n, 3)).astype(np.float32)
    return LidarSweep(stamp_ns, frame_id, pts, rng.uniform(0, 255, n).astype(np.float32),
                      (np.arange(n) % 32).astype(np.int64))


def pose_at(stamp_ns: int) -> PoseSample:
    t = (stamp_ns - T0_NS) / NS
    return PoseSample(stamp_ns, SE3.from_se2(SE2(SPEED_MPS * t, 0.0, 0.0)), velocity_mps=np.array([SPEED_MPS, 0, 0]))


def tracks_at(stamp_ns: int, k: int) -> TrackedObjects:
    return TrackedObjects(stamp_ns, "map", np.array([7, 8]), np.array([1, 5], np.uint8),
                          np.array([[10.0 + k, 2.0], [0.0, -3.0]]), np.array([0.0, math.pi / 2]),
                          np.array([[1.0, 0.0], [0.0, 1.2]]), np.array([[4.5, 1.8], [0.6, 0.6]]))


def ground_at(stamp_ns: int, name: str) -> GroundLayer:
    v = np.full((6, 8), np.nan, np.float32)
    v[2:4, :] = 0.9 if name == "markings" else 1.0
    return GroundLayer(stamp_ns, "map", name, 0.2, SE3.from_se2(SE2(-0.8, -0.6, 0.0)), v)


def write_log(path: Path, fmt: str = "mcap", n: int = 10, *, stamps: list[int] | None = None,
              pose_stamps: list[int] | None = None, pose_fn: Callable[[int], PoseSample] = pose_at,
              sweep_fn: Callable[[int, int], LidarSweep] | None = None, extras: bool = True,
              topics: dict[str, tuple[str, str]] = SIM_TOPICS) -> Path:
    """Sweeps at ``stamps`` (default 10 Hz), poses at ``pose_stamps`` (default the same), tracks, ground, gnss."""
    stamps = stamps if stamps is not None else [T0_NS + k * DT_NS for k in range(n)]
    pose_stamps = pose_stamps if pose_stamps is not None else stamps
    with LogWriter(path, fmt, topics) as w:
        w.write_static_tf(stamps[0], "base_link", "lidar", SE3.from_se2(SE2(1.2, 0.0, 0.0), 1.8))
        envelope = np.maximum.accumulate(np.array(stamps, dtype=np.int64))  # sweeps keep their list order
        events = [(t, 0, k) for k, t in enumerate(pose_stamps)] + [(int(envelope[k]), 1, k) for k in range(len(stamps))]
        if pose_stamps is stamps:  # pairwise in list order (lets stamps go back in write order)
            events = [e for k in range(len(stamps)) for e in ((stamps[k], 0, k), (stamps[k], 1, k))]
        else:
            events.sort()
        for t, kind, k in events:
            if kind == 1:
                t = stamps[k]
            if kind == 0:
                w.write_pose(pose_fn(t))
                if extras:
                    w.write_gnss(GnssFix(t, 49.0, 8.4 + 1e-5 * (t - T0_NS) / NS, 110.0))
                continue
            w.write_lidar(sweep_fn(t, k) if sweep_fn else sweep(t, seed=k))
            if extras:
                w.write_tracks(tracks_at(t, k))
                w.write_ground(ground_at(t, "markings"))
                w.write_ground(ground_at(t, "semantics"))
    return path


def as_written(db3: Path) -> Path:
    """Give a sqlite3 log log-times in write order, so header stamps can go back while log time goes on."""
    import sqlite3

    con = sqlite3.connect(db3)
    con.execute("UPDATE messages SET timestamp = ? + id * 1000", (T0_NS,))
    con.commit()
    con.close()
    return db3
