"""The nightly validate pipeline: per log replay -> fusion -> inference -> segments -> evidence, then decisions.

Per log, results are cached under ``cache_dir/<key>/`` where the key hashes the log files, the map, the
model and the config: a rerun after a crash, or with more logs, only processes what changed. A cache entry
holds the frames' detections (map frame), the ego poses and small PNG snapshots of grid and prediction.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import shutil
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from mapcheck.changes import DetectionRates, EvidenceAccumulator, FrameDetections, decide
from mapcheck.changes.decide import DecisionParams, Finding
from mapcheck.config import Config
from mapcheck.errors import InputNotFoundError, LogError
from mapcheck.geo import SE2
from mapcheck.grid.fusion import Fuser, GridFrame
from mapcheck.hdmap import HDMap
from mapcheck.io import atomic_dir
from mapcheck.lines import Segment, Threshold, mask_to_segments, threshold_map
from mapcheck.typing import FloatArray

CACHE_VERSION = "5"


def checkpoint_sha256(weights: Path, sidecar: Path) -> str:
    """SHA-256 of a checkpoint's weights and its sidecar metadata (threshold and rates change results too)."""
    parts = [file_sha256(weights)] + ([file_sha256(sidecar)] if sidecar.is_file() else [])
    return hashlib.sha256("|".join(parts).encode()).hexdigest()


def file_sha256(path: Path, chunk: int = 1 << 20) -> str:
    """SHA-256 of a file (or of all files of a folder, in name order)."""
    h = hashlib.sha256()
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    for p in files:
        h.update(p.name.encode())
        with p.open("rb") as fh:
            while b := fh.read(chunk):
                h.update(b)
    return h.hexdigest()


@dataclass(frozen=True)
class LogInput:
    """One log: a file, a rosbag2 folder, or several split files replayed as one."""

    paths: tuple[Path, ...]

    @property
    def name(self) -> str:
        """Display name (the first file's name, + count of splits)."""
        extra = f" (+{len(self.paths) - 1})" if len(self.paths) > 1 else ""
        return f"{self.paths[0].name}{extra}"

    def sha256(self) -> str:
        """Hash over all parts."""
        return hashlib.sha256("".join(file_sha256(p) for p in self.paths).encode()).hexdigest()


@dataclass
class LogResult:
    """What one log contributed: frames with detections, snapshots, issues and stage timings."""

    log: str
    sha256: str
    frames: list[FrameDetections]
    snapshots: dict[int, Path] = field(default_factory=dict)  # PNG files on disk, so memory stays flat
    issues: list[str] = field(default_factory=list)
    stages_s: dict[str, float] = field(default_factory=dict)
    log_duration_s: float = 0.0
    cached: bool = False
    ego_trace: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))  # (N, 3) t_s, x_m, y_m per sweep


def snapshot_png(grid: GridFrame, prob: np.ndarray, detections_ego: Sequence[Segment]) -> bytes:
    """A small PNG, driving direction up: the grid as colour beside the prediction with its segments.

    Colour: red intensity, green occupancy (unknown is black), blue markings; detected segments in green.
    Cheap enough to make for every inference frame.
    """

    def ch(name: str) -> np.ndarray:
        if name not in grid.channels:
            return np.zeros(grid.spec.shape, np.uint8)
        out: np.ndarray = (np.clip(grid.grid[grid.channels.index(name)], 0, 1) * 255).astype(np.uint8)
        return out

    occ = ch("occupancy").astype(np.int16)
    occ = np.clip((occ - 128) * 2, 0, 255).astype(np.uint8)  # 0.5 (unknown) -> black
    inputs = np.dstack([ch("markings"), occ, ch("intensity")])  # BGR
    pred = cv2.applyColorMap((np.clip(prob, 0, 1) * 255).astype(np.uint8), cv2.COLORMAP_MAGMA)
    for s in detections_ego:
        rc = grid.spec.ego_to_cell(s.as_array())
        a, b = (int(round(rc[0, 1])), int(round(rc[0, 0]))), (int(round(rc[1, 1])), int(round(rc[1, 0])))
        cv2.line(pred, a, b, (80, 255, 80), 1)
    img = np.concatenate([inputs, np.full((grid.spec.height, 4, 3), 255, np.uint8), pred], axis=1)
    ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise LogError("could not encode a snapshot PNG")
    return bytes(buf.tobytes())


@dataclass
class ReplayStats:
    """What a prediction pass learned about its log besides the predictions."""

    duration_s: float = 0.0
    issues: list[str] = field(default_factory=list)
    stages_s: dict[str, float] = field(default_factory=lambda: {"replay_fusion": 0.0, "inference": 0.0, "lines": 0.0})
    frames: int = 0
    stopped: dict[int, tuple[tuple[float, float, float], ...]] = field(default_factory=dict)
    moving: dict[int, tuple[tuple[float, float, float, float, float], ...]] = field(default_factory=dict)
    ego_trace: list[tuple[float, float, float]] = field(default_factory=list)  # (t_s, x_m, y_m) of every sweep


STOPPED_MPS = 0.5
VEHICLE_LABELS = (1, 2, 3)  # car, truck, bus


def _vehicle_speeds(tracks: Any, grid: GridFrame) -> tuple[np.ndarray, np.ndarray]:
    """(indices, speeds in m/s) of the tracked vehicles seen within a second of the grid's stamp."""
    if tracks is None or not tracks.n or abs(grid.stamp_ns - tracks.stamp_ns) > 1_000_000_000:
        return np.zeros(0, np.int64), np.zeros(0)
    idx = np.flatnonzero(np.isin(tracks.label, VEHICLE_LABELS))
    v = tracks.velocity_mps[idx]
    return idx, np.hypot(v[:, 0], v[:, 1])


def stopped_vehicles(tracks: Any, grid: GridFrame, prev: GridFrame | None) -> tuple[tuple[float, float, float], ...]:
    """Stationary vehicles at the grid's stamp, (x_m, y_m, yaw_rad) in the map frame.

    Tracked cars, trucks and buses slower than 0.5 m/s seen within the last second, and the ego when it moved
    slower than that since the previous grid.
    """
    idx, speed = _vehicle_speeds(tracks, grid)
    keep = idx[speed < STOPPED_MPS]
    out = [(float(tracks.xy_m[k, 0]), float(tracks.xy_m[k, 1]), float(tracks.yaw_rad[k])) for k in keep]
    if prev is not None and grid.stamp_ns > prev.stamp_ns:
        a, b = prev.map_T_ego.to_se2(), grid.map_T_ego.to_se2()
        dt = (grid.stamp_ns - prev.stamp_ns) / 1e9
        if math.hypot(b.x_m - a.x_m, b.y_m - a.y_m) / dt < STOPPED_MPS:
            c, s_ = math.cos(b.yaw_rad), math.sin(b.yaw_rad)
            out.append((b.x_m + 1.4 * c, b.y_m + 1.4 * s_, b.yaw_rad))  # vehicle centre, 1.4 m ahead of the axle
    return tuple(out)


MOVING_MPS = 3.0


def moving_vehicles(tracks: Any, grid: GridFrame) -> tuple[tuple[float, float, float, float, float], ...]:
    """Tracked cars, trucks and buses faster than MOVING_MPS at the grid's stamp: (id, x_m, y_m, vx, vy), map frame."""
    idx, speed = _vehicle_speeds(tracks, grid)
    if not idx.shape[0]:
        return ()
    xy, v = tracks.xy_m, tracks.velocity_mps
    return tuple(
        (float(tracks.track_id[k]), float(xy[k, 0]), float(xy[k, 1]), float(v[k, 0]), float(v[k, 1]))
        for k in idx[speed > MOVING_MPS]
    )


def model_threshold(predictor: Any, config: Config) -> Threshold:
    """The segmentation threshold: config ``model.threshold`` if > 0; else the checkpoint's tuned one.

    A checkpoint may carry ``inference.threshold_by_range`` (``{"range_m": [...], "threshold": [...]}``, tuned
    per range bin on validation towns): that gives a per-cell map (``lines.threshold_map``). Else its scalar
    ``inference.threshold``, else 0.5.
    """
    t = float(config.get("model", "threshold"))
    if t > 0:
        return t
    meta = getattr(getattr(predictor, "checkpoint", None), "meta", {}) or {}
    inference = meta.get("inference") or {}
    by_range = inference.get("threshold_by_range")
    if by_range:
        return threshold_map(predictor.spec, by_range["range_m"], by_range["threshold"])
    return float(inference.get("threshold", 0.5))


def iter_predictions(
    log: LogInput,
    predictor: Any,
    config: Config,
    stats: ReplayStats,
    progress: Callable[[float], None] | None = None,
) -> Iterator[tuple[GridFrame, np.ndarray, list[Segment]]]:
    """Yield (grid, probability, ego-frame segments) every 1/``validate.inference_hz`` s of log time.

    Every sweep is fused; inference runs in batches of the predictor's batch size.
    """
    spec = predictor.spec
    fuser = Fuser(spec, config)
    period_ns = int(1e9 / float(config.get("validate", "inference_hz")))
    threshold = model_threshold(predictor, config)
    merge = (
        float(config.get("lines", "merge_dist_m")),
        float(config.get("lines", "merge_angle_deg")),
        float(config.get("lines", "merge_max_gap_m")),
    )
    min_len = float(config.get("lines", "min_length_m"))
    batch = max(1, int(getattr(predictor, "batch_size", 4)))
    st = stats.stages_s

    def infer(pending: list[GridFrame]) -> np.ndarray:
        t0 = time.perf_counter()
        probs = predictor.predict(np.stack([g.grid for g in pending]), channels=pending[0].channels)
        st["inference"] += time.perf_counter() - t0
        return np.asarray(probs)

    def segments(pending: list[GridFrame], probs: np.ndarray) -> Iterator[tuple[GridFrame, np.ndarray, list[Segment]]]:
        for g, prob in zip(pending, probs, strict=True):
            t0 = time.perf_counter()
            segs = mask_to_segments(prob, spec, threshold, 3, min_len, merge[0], merge[1], merge[2])
            st["lines"] += time.perf_counter() - t0
            yield g, prob, segs

    # With validate.overlap_inference the network runs on a second thread (torch releases the GIL) while the
    # next batch is fused; results come out in the same order, one batch later.
    pool = ThreadPoolExecutor(1, thread_name_prefix="mapcheck-infer") if config.get("validate", "overlap_inference") \
        else None
    inflight: list[tuple[list[GridFrame], Future[np.ndarray]]] = []

    def flush(pending: list[GridFrame]) -> Iterator[tuple[GridFrame, np.ndarray, list[Segment]]]:
        """Infer a batch; with the pool, yield the one before it (all that is left when ``pending`` is empty)."""
        if pool is None:
            if pending:
                yield from segments(pending, infer(pending))
            return
        if pending:
            inflight.append((pending, pool.submit(infer, pending)))
        while len(inflight) > (1 if pending else 0):
            done, fut = inflight.pop(0)
            yield from segments(done, fut.result())

    try:
        yield from _fuse_and_infer(log, config, stats, fuser, period_ns, batch, flush, progress)
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)


def _fuse_and_infer(
    log: LogInput,
    config: Config,
    stats: ReplayStats,
    fuser: Fuser,
    period_ns: int,
    batch: int,
    flush: Callable[[list[GridFrame]], Iterator[tuple[GridFrame, np.ndarray, list[Segment]]]],
    progress: Callable[[float], None] | None,
) -> Iterator[tuple[GridFrame, np.ndarray, list[Segment]]]:
    """The replay loop of ``iter_predictions``: fuse every sweep, snapshot at the inference rate, flush batches."""
    from mapcheck.logs.replay import open_log

    st = stats.stages_s

    with open_log(list(log.paths), config) as replay:
        stats.duration_s = float(replay.duration_s)
        next_ns: int | None = None
        start_ns: int | None = None
        pending: list[GridFrame] = []
        prev: GridFrame | None = None
        t0 = time.perf_counter()
        for frame in replay.frames(prepare=fuser.prepare_frame):
            fuser.update(frame)
            stats.frames += 1
            xyz = frame.map_T_base.translation
            stats.ego_trace.append((frame.stamp_ns * 1e-9, float(xyz[0]), float(xyz[1])))
            if start_ns is None:
                start_ns = frame.stamp_ns
                next_ns = frame.stamp_ns + period_ns
            assert next_ns is not None
            if frame.stamp_ns < next_ns:
                continue
            next_ns += period_ns * max(1, (frame.stamp_ns - next_ns) // period_ns + 1)
            snap = fuser.snapshot()
            stats.stopped[snap.stamp_ns] = stopped_vehicles(fuser.last_tracks, snap, prev)
            stats.moving[snap.stamp_ns] = moving_vehicles(fuser.last_tracks, snap)
            prev = snap
            pending.append(snap)
            if progress is not None and stats.duration_s > 0:
                progress(min(1.0, (frame.stamp_ns - start_ns) / 1e9 / stats.duration_s))
            if len(pending) >= batch:
                st["replay_fusion"] += time.perf_counter() - t0
                yield from flush(pending)
                pending = []
                t0 = time.perf_counter()
        st["replay_fusion"] += time.perf_counter() - t0
        if pending:
            yield from flush(pending)
        yield from flush([])  # what is still in flight
        stats.issues = [str(i) for i in replay.issues]
    if start_ns is None:
        raise LogError("the log has no usable lidar sweeps", where=log.name, hint="check `mapcheck inspect LOG`")


def process_log(
    log: LogInput,
    predictor: Any,
    config: Config,
    snapshot_dir: Path,
    progress: Callable[[float], None] | None = None,
) -> LogResult:
    """Detections (map frame) of one log at ``validate.inference_hz``.

    A PNG snapshot per frame goes to ``snapshot_dir``, not into memory, so memory stays flat in log length.
    """
    t_all = time.perf_counter()
    stats = ReplayStats()
    frames: list[FrameDetections] = []
    snaps: dict[int, Path] = {}
    snapshot_dir.mkdir(parents=True, exist_ok=True)
    for g, prob, segs in iter_predictions(log, predictor, config, stats, progress):
        t0 = time.perf_counter()
        pose = g.map_T_ego.to_se2()
        dets = tuple(s.transformed(pose, "map") for s in segs)
        frames.append(FrameDetections(log.name, g.stamp_ns, pose, dets, stats.stopped.pop(g.stamp_ns, ()),
                                      stats.moving.pop(g.stamp_ns, ())))
        snaps[g.stamp_ns] = snapshot_dir / f"{g.stamp_ns}.png"
        snaps[g.stamp_ns].write_bytes(snapshot_png(g, prob, segs))
        stats.stages_s["lines"] += time.perf_counter() - t0
    stages = dict(stats.stages_s)
    stages["total"] = time.perf_counter() - t_all
    trace = np.asarray(stats.ego_trace, dtype=np.float64).reshape(-1, 3)
    return LogResult(log.name, log.sha256(), frames, snaps, stats.issues, stages, stats.duration_s, ego_trace=trace)


# ---------------------------------------------------------------- cache


def cache_key(log_sha: str, map_sha: str, model_sha: str, config_hash: str) -> str:
    """The cache key of one log's result."""
    return hashlib.sha256(f"{CACHE_VERSION}|{log_sha}|{map_sha}|{model_sha}|{config_hash}".encode()).hexdigest()[:32]


def _seg_json(s: Segment) -> list[float]:
    return [*s.p_start.tolist(), *s.p_end.tolist(), s.score]


def staging_dir(cache_dir: Path, key: str) -> Path:
    """Where a log's snapshots are written while it is processed (moved into the entry by ``save_cached``)."""
    return cache_dir / f".{key}.staging"


def save_cached(cache_dir: Path, key: str, res: LogResult) -> LogResult:
    """Store a log result atomically; its snapshot files move into the entry. Returns it with the new paths."""
    with atomic_dir(cache_dir / key) as tmp:
        doc = {
            "log": res.log,
            "sha256": res.sha256,
            "issues": res.issues,
            "stages_s": res.stages_s,
            "log_duration_s": res.log_duration_s,
            "frames": [
                {
                    "stamp_ns": f.stamp_ns,
                    "pose": [f.map_T_ego.x_m, f.map_T_ego.y_m, f.map_T_ego.yaw_rad],
                    "detections": [_seg_json(s) for s in f.detections],
                    "stopped": [list(v) for v in f.stopped_xyh],
                    "moving": [list(v) for v in f.moving_xyv],
                }
                for f in res.frames
            ],
            "ego_trace": np.round(res.ego_trace, 3).tolist(),
        }
        (tmp / "result.json").write_text(json.dumps(doc), encoding="utf-8")
        snap_dir = tmp / "snapshots"
        snap_dir.mkdir()
        for png in res.snapshots.values():
            os.replace(png, snap_dir / png.name)
    shutil.rmtree(staging_dir(cache_dir, key), ignore_errors=True)
    final = cache_dir / key / "snapshots"
    return dataclasses.replace(res, snapshots={s: final / p.name for s, p in res.snapshots.items()})


def load_cached(cache_dir: Path, key: str) -> LogResult | None:
    """A cached result, or None when absent or unreadable."""
    p = cache_dir / key / "result.json"
    if not p.is_file():
        return None
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
        frames = [
            FrameDetections(
                doc["log"],
                int(f["stamp_ns"]),
                SE2(*f["pose"]),
                tuple(Segment(d[:2], d[2:4], frame="map", score=d[4]) for d in f["detections"]),
                tuple((float(a), float(b), float(c)) for a, b, c in f.get("stopped", [])),
                tuple((float(i), float(x), float(y), float(vx), float(vy)) for i, x, y, vx, vy in f.get("moving", [])),
            )
            for f in doc["frames"]
        ]
        trace = np.asarray(doc.get("ego_trace", []), dtype=np.float64).reshape(-1, 3)
    except (OSError, ValueError, KeyError, TypeError):
        return None
    snaps = {int(q.stem): q for q in sorted((cache_dir / key / "snapshots").glob("*.png"))}
    return LogResult(
        doc["log"],
        doc["sha256"],
        frames,
        snaps,
        list(doc["issues"]),
        dict(doc["stages_s"]),
        float(doc["log_duration_s"]),
        cached=True,
        ego_trace=trace,
    )


# ---------------------------------------------------------------- whole run


def expand_logs(specs: Sequence[str]) -> list[LogInput]:
    """Paths, globs, or ``@file`` lists of paths -> logs (a path with ``+`` joins split files into one log)."""
    out: list[LogInput] = []
    for spec in specs:
        if spec.startswith("@"):
            listing = Path(spec[1:])
            if not listing.is_file():
                raise InputNotFoundError(f"log list not found: {listing}", hint="pass @FILE with one log per line")
            out += expand_logs([ln.strip() for ln in listing.read_text().splitlines() if ln.strip() and ln[0] != "#"])
            continue
        parts = spec.split("+")
        paths: list[Path] = []
        for part in parts:
            if any(ch in part for ch in "*?["):
                matches = (
                    sorted(Path().glob(part))
                    if not Path(part).is_absolute()
                    else sorted(Path(Path(part).anchor).glob(str(Path(part).relative_to(Path(part).anchor))))
                )
                if not matches:
                    raise InputNotFoundError(f"no log matches {part!r}", hint="check the glob")
                if len(parts) == 1:
                    out += [LogInput((m,)) for m in matches]
                    continue
                paths += matches
            else:
                p = Path(part)
                if not p.exists():
                    raise InputNotFoundError(f"log not found: {p}", hint="check the LOG path")
                paths.append(p)
        if paths:
            out.append(LogInput(tuple(paths)))
    seen: set[tuple[Path, ...]] = set()
    uniq = []
    for lg in out:
        if lg.paths not in seen:
            seen.add(lg.paths)
            uniq.append(lg)
    return uniq


def decision_params(config: Config) -> DecisionParams:
    """DecisionParams from the [validate] section."""
    return DecisionParams(moved_threshold_m=float(config.get("validate", "moved_threshold_m")))


def accumulate(hdmap: HDMap, spec: Any, results: Sequence[LogResult], config: Config) -> EvidenceAccumulator:
    """Evidence over all logs' frames, in log order then time order (deterministic)."""
    acc = EvidenceAccumulator(
        hdmap,
        spec,
        max_range_m=float(config.get("validate", "max_range_m")),
        search_margin_m=float(config.get("associate", "search_margin_m")),
    )
    for res in sorted(results, key=lambda r: (r.log, r.sha256)):
        acc.add_frames(res.frames)
        acc.add_ego_trace(res.log, res.ego_trace)
    return acc


def run_decisions(
    hdmap: HDMap, spec: Any, results: Sequence[LogResult], config: Config, rates: DetectionRates
) -> list[Finding]:
    """Accumulate and decide."""
    return decide(accumulate(hdmap, spec, results, config), rates, decision_params(config))


def realtime_factor(results: Sequence[LogResult]) -> float:
    """Log seconds per wall second over the processed (not cached) logs; nan when none was processed."""
    done = [r for r in results if not r.cached]
    wall = sum(r.stages_s.get("total", 0.0) for r in done)
    return sum(r.log_duration_s for r in done) / wall if wall > 0 else math.nan
