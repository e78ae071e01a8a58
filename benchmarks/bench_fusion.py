"""Fusion time per sweep (one core) for synthetic 32-beam and 128-beam sweeps, and replay + fusion real-time factor.

    .venv/bin/python benchmarks/bench_fusion.py [--sweeps 40] [--replay-seconds 10] [--no-replay] [--log LOG]
        [--repeat N] [--logs-only] [--keep-synthetic PATH]

Single-threaded: OMP/OpenBLAS/MKL threads and OpenCV threads are set to 1 before anything is imported.
The scene is a street canyon (buildings both sides, parked cars, paint) with three moving cars; the ego drives
1 m per sweep so the accumulator re-centres along the way. Figures are printed, not asserted.
"""

from __future__ import annotations

import os
import sys

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[1]))  # tests.grid.synthetic

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import statistics  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from mapcheck.geo import SE2  # noqa: E402
from mapcheck.grid.fusion import Fuser  # noqa: E402
from mapcheck.logs.types import PoseSample, SensorFrame  # noqa: E402
from tests.grid.synthetic import Box, Paint, make_frame, tracks_of  # noqa: E402

cv2.setNumThreads(1)
NS = 1_000_000_000


def scene(t_s: float) -> tuple[list[Box], list[Paint], np.ndarray, np.ndarray]:
    boxes = []
    k0 = int(10.0 * t_s // 12.0)
    for k in range(k0 - 10, k0 + 11):  # buildings within ~120 m of the ego
        x = 12.0 * k
        boxes.append(Box(x, 16.0, 0.0, 10.0, 6.0, 0.0, 12.0))
        boxes.append(Box(x + 5.0, -16.0, 0.0, 10.0, 6.0, 0.0, 9.0))
        boxes.append(Box(x + 3.0, 7.5, 0.0, 4.5, 1.8, 0.0, 1.5))
    movers_xy = np.array([[30.0 + 10.0 * t_s, -2.0], [80.0 - 8.0 * t_s, 2.0], [50.0, -30.0 + 6.0 * t_s]])
    movers_v = np.array([[10.0, 0.0], [-8.0, 0.0], [0.0, 6.0]])
    for (x, y), (vx, vy) in zip(movers_xy, movers_v, strict=True):
        boxes.append(Box(float(x), float(y), float(np.arctan2(vy, vx)), 4.5, 1.8, 0.0, 1.6))
    paint = [Paint(20.0 * k, 0.0, 0.0, 3.0, 0.15) for k in range(-5, 40)] + [Paint(60.0, -2.0, 0.0, 0.5, 3.5)]
    return boxes, paint, movers_xy, movers_v


def frames(n: int, beams: int, n_az: int) -> list[SensorFrame]:
    """Sweeps of the scene with the movers' tracks (ego at 10 m/s, 10 Hz)."""
    out = []
    for i in range(n):
        t_s = 0.1 * i
        boxes, paint, mxy, mv = scene(t_s)
        tr = tracks_of(int(t_s * NS), [1, 2, 3], mxy, mv)
        out.append(make_frame(int(t_s * NS), SE2(10.0 * t_s, 0.0, 0.0), boxes, paint, tracks=tr, n_beams=beams,
                              n_azimuth=n_az, fov_deg=(-25.0, 15.0)))
    return out


def without_tracks(fr: list[SensorFrame]) -> list[SensorFrame]:
    return [dataclasses.replace(x, tracks=None) for x in fr]


def bench(label: str, fr: list[SensorFrame]) -> None:
    f = Fuser()
    f.update(fr[0])  # warm-up (allocations, OpenCV kernels)
    times = []
    for x in fr[1:]:
        t = time.perf_counter()
        f.update(x)
        times.append(time.perf_counter() - t)
    snaps = []
    for _ in range(5):
        t = time.perf_counter()
        f.snapshot()
        snaps.append(time.perf_counter() - t)
    pts = statistics.mean(x.sweep.n_points for x in fr)
    med = statistics.median(times) * 1e3
    p90 = float(np.percentile(times, 90)) * 1e3
    print(
        f"{label:32s} {pts:9.0f} pts  update median {med:6.2f} ms  p90 {p90:6.2f} ms  "
        f"= {med / pts * 1e5:5.2f} ms/100k pts  snapshot {statistics.median(snaps) * 1e3:5.2f} ms  "
        f"shifts {f.world.n_shifts}  accumulator {f.world.nbytes / 1e6:.1f} MB"
    )


def cpu_ticks() -> tuple[int, int]:
    """(steal, total) CPU ticks from /proc/stat (Linux; zeros elsewhere): how much the hypervisor took."""
    try:
        vals = [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    except OSError:
        return 0, 0
    return (vals[7] if len(vals) > 7 else 0), sum(vals)


MODES = {
    "in-process": (False, False),
    "second process": (True, False),
    "second process + lidar prep": (True, True),
}


def replay_and_fuse(log: Path, label: str, prefetch: bool = True, prepare: bool = True) -> float:
    """Wall time of open_log + frames() + Fuser.update over a whole log, against the log's duration."""
    from mapcheck.config import Config
    from mapcheck.logs.replay import open_log

    steal0, total0 = cpu_ticks()
    t = time.perf_counter()
    t_fuse, count, pts, prepared = 0.0, 0, 0, 0
    mode = "in-process replay"
    if prefetch:
        mode = "replay in a second process" + (", lidar prepared there" if prepare else "")
    label = f"{label} ({mode})"
    with open_log(str(log), Config.default()) as rep:
        f = Fuser()
        for x in rep.frames(prefetch=prefetch, prepare=f.prepare_frame if prepare else None):
            a = time.perf_counter()
            f.update(x)
            t_fuse += time.perf_counter() - a
            count, pts, prepared = count + 1, pts + x.sweep.n_points, prepared + ("lidar" in x.prepared)
        log_s = rep.duration_s
    wall = time.perf_counter() - t
    steal1, total1 = cpu_ticks()
    steal = 100.0 * (steal1 - steal0) / max(total1 - total0, 1)
    print(
        f"replay+fusion {label}: {count} sweeps ({pts / max(count, 1):.0f} pts), {log_s:.1f} s of log in "
        f"{wall:.2f} s wall (fusion {t_fuse:.2f} s, replay+open {wall - t_fuse:.2f} s) = {log_s / wall:.1f}x real "
        f"time; CPU steal {steal:.0f} %" + (f"; {prepared} frames prepared in the replay process" if prepare else "")
    )
    return log_s / wall


def bench_replay(seconds: float, keep: Path | None = None) -> None:
    """Write the synthetic 32-beam log (to ``keep`` when given, else a temporary file) and replay+fuse it."""
    from mapcheck.logs.writer import LogWriter

    fr = frames(int(seconds * 10), 32, 1024)
    with tempfile.TemporaryDirectory() as d:
        log = keep if keep is not None else Path(d) / "bench.mcap"
        log.parent.mkdir(parents=True, exist_ok=True)
        log.unlink(missing_ok=True)
        with LogWriter(log, "mcap") as w:
            w.write_static_tf(0, "base_link", "lidar", fr[0].base_T_sensor)
            for x in fr:
                w.write_pose(PoseSample(x.stamp_ns, x.map_T_base))
                w.write_lidar(x.sweep)
                assert x.tracks is not None
                w.write_tracks(x.tracks)
            w.write_pose(PoseSample(fr[-1].stamp_ns + NS // 10, fr[-1].map_T_base))
        replay_and_fuse(log, "synthetic 32-beam 10 Hz mcap")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sweeps", type=int, default=40)
    ap.add_argument("--replay-seconds", type=float, default=10.0)
    ap.add_argument("--no-replay", action="store_true")
    ap.add_argument("--log", action="append", default=[], help="also replay+fuse this log (e.g. a simulated drive)")
    ap.add_argument("--repeat", type=int, default=1, help="replay+fuse each --log this often, 3 ways interleaved")
    ap.add_argument("--logs-only", action="store_true", help="only the --log runs (no synthetic figures)")
    ap.add_argument("--keep-synthetic", type=Path, help="write the synthetic log here (to rerun it with --log)")
    a = ap.parse_args()
    for beams, n_az in () if a.logs_only else ((32, 1024), (128, 1800)):
        fr = frames(a.sweeps, beams, n_az)
        bench(f"{beams}-beam x {n_az} (log tracks)", fr)
        bench(f"{beams}-beam x {n_az} (derived tracks)", without_tracks(fr))
    if not (a.no_replay or a.logs_only):
        bench_replay(a.replay_seconds, a.keep_synthetic)
    for p in a.log:
        factors: dict[str, list[float]] = {m: [] for m in MODES}
        for _ in range(a.repeat):
            for m, (prefetch, prepare) in MODES.items():
                factors[m].append(replay_and_fuse(Path(p), Path(p).name, prefetch, prepare))
        for m, xs in factors.items():
            print(f"{Path(p).name} {m}: median "
                  f"{statistics.median(xs):.1f}x real time over {len(xs)} runs ({', '.join(f'{x:.1f}' for x in xs)})")

if __name__ == "__main__":
    main()
