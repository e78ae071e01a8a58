"""Per-log processing: replay -> fusion -> inference -> segments -> map-frame detections.

The network runs on a second thread while the next batch is fused (``validate.overlap_inference``).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mapcheck.changes.evidence import FrameDetections
from mapcheck.changes.traffic import moving_vehicles, stopped_vehicles
from mapcheck.config import Config
from mapcheck.detect.segments import Segment, Threshold, mask_to_segments, threshold_map
from mapcheck.errors import LogError
from mapcheck.grid.fusion import CHANNEL_INPUTS, Fuser, GridFrame
from mapcheck.logs.issues import ReplayIssue
from mapcheck.model.api import StopLinePredictor
from mapcheck.typing import FloatArray
from mapcheck.validate.inputs import LogInput
from mapcheck.validate.snapshot import snapshot_png

# Issue kinds of a validate run besides the replay's (mapcheck.logs.issues.ISSUE_KINDS): each skips its log.
SKIP_KINDS: dict[str, str] = {
    "log_unreadable": "the log cannot be replayed (not a log, no lidar/pose topic, no usable sweep); skipped",
    "no_inference_frame": "the log is shorter than one inference period; skipped",
    "no_map_overlap": "the drive is nowhere near the map (ego poses or GNSS fixes); skipped",
}


def issue_dict(issue: ReplayIssue) -> dict[str, Any]:
    """A ReplayIssue as a structured issue: kind, severity, message, topic and time (s of its stamp, or None)."""
    time_s = None if issue.stamp_ns is None else round(issue.stamp_ns * 1e-9, 3)
    return {"kind": issue.kind, "severity": issue.severity, "message": issue.message, "topic": issue.topic,
            "time": time_s}


def make_issue(kind: str, message: str, severity: str = "error") -> dict[str, Any]:
    """A structured issue of the run itself (no topic, no time), e.g. one of SKIP_KINDS."""
    return {"kind": kind, "severity": severity, "message": message, "topic": None, "time": None}


def as_issue(item: object) -> dict[str, Any]:
    """A structured issue from a stored one.

    A dict gets the missing fields; a string (a result cached before issues were structured) becomes kind
    ``unknown`` with the string as its message.
    """
    if not isinstance(item, dict):
        return make_issue("unknown", str(item), "warning")
    t = item.get("time")
    return {
        "kind": str(item.get("kind") or "unknown"),
        "severity": str(item.get("severity") or "warning"),
        "message": str(item.get("message", "")),
        "topic": None if item.get("topic") is None else str(item["topic"]),
        "time": float(t) if isinstance(t, int | float) and not isinstance(t, bool) else None,
    }


@dataclass
class LogResult:
    """What one log contributed: frames with detections, snapshots, issues and stage timings.

    ``issues`` are structured (``issue_dict``); an issue of a SKIP_KINDS kind means the log is not used.
    ``channels`` are fusion's input counts (``Fuser.channel_frames``; None when not recorded).
    """

    log: str
    sha256: str
    frames: list[FrameDetections]
    snapshots: dict[int, Path] = field(default_factory=dict)  # PNG files on disk, so memory stays flat
    issues: list[dict[str, Any]] = field(default_factory=list)
    stages_s: dict[str, float] = field(default_factory=dict)
    log_duration_s: float = 0.0
    cached: bool = False
    ego_trace: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))  # (N, 3) t_s, x_m, y_m per sweep
    channels: dict[str, int] | None = None

    def skip_issue(self) -> dict[str, Any] | None:
        """The first issue that makes this log skipped (a SKIP_KINDS kind), or None."""
        return next((i for i in self.issues if i.get("kind") in SKIP_KINDS), None)


@dataclass
class ReplayStats:
    """What a prediction pass learned about its log besides the predictions.

    ``records`` are the replay's issues, structured (``issue_dict``); ``issues`` the same as one-line strings.
    """

    duration_s: float = 0.0
    issues: list[str] = field(default_factory=list)
    records: list[dict[str, Any]] = field(default_factory=list)
    stages_s: dict[str, float] = field(default_factory=lambda: {"replay_fusion": 0.0, "inference": 0.0, "lines": 0.0})
    frames: int = 0
    stopped: dict[int, tuple[tuple[float, float, float], ...]] = field(default_factory=dict)
    moving: dict[int, tuple[tuple[float, float, float, float, float], ...]] = field(default_factory=dict)
    ego_trace: list[tuple[float, float, float]] = field(default_factory=list)  # (t_s, x_m, y_m) of every sweep
    channels: dict[str, int] = field(default_factory=dict)  # the fuser's channel_frames after the replay


def model_threshold(predictor: StopLinePredictor, config: Config) -> Threshold:
    """The segmentation threshold: config ``model.threshold`` if > 0; else the checkpoint's tuned one.

    A checkpoint may carry ``inference.threshold_by_range`` (``{"range_m": [...], "threshold": [...]}``, tuned
    per range bin on validation towns): that gives a per-cell map (``lines.threshold_map``). Else its scalar
    ``inference.threshold``, else 0.5.
    """
    t = float(config.get("model", "threshold"))
    if t > 0:
        return t
    inference = predictor.checkpoint.meta.get("inference") or {}
    by_range = inference.get("threshold_by_range")
    if by_range:
        return threshold_map(predictor.spec, by_range["range_m"], by_range["threshold"])
    return float(inference.get("threshold", 0.5))


def iter_predictions(
    log: LogInput,
    predictor: StopLinePredictor,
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
    batch = max(1, int(predictor.batch_size))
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
    """The replay loop of ``iter_predictions``: fuse every sweep, snapshot at the inference rate, flush batches.

    A frame stamped before the one before it is a clock reset (the replay reports it as ``clock_backwards``):
    the inference schedule restarts at the new clock.
    """
    from mapcheck.logs.replay import open_log
    from mapcheck.validate.remote import fetched

    st = stats.stages_s
    t_fetch = time.perf_counter()
    if log.remote:  # its identity (metadata only) as of before the fetch: the store key and the result agree
        log.sha256()
    # A URL part is fetched here, where the log is replayed (a worker), into a temp folder removed afterwards.
    with fetched(log.paths) as local, open_log(local.paths, config) as replay:
        if log.remote:
            st["fetch"] = time.perf_counter() - t_fetch
        stats.duration_s = float(replay.duration_s)
        next_ns: int | None = None
        last_ns: int | None = None
        elapsed_ns = 0  # stamp time covered so far, summed over clock resets (for progress)
        pending: list[GridFrame] = []
        prev: GridFrame | None = None
        t0 = time.perf_counter()
        stats.channels = fuser.channel_frames  # the same dict: up to date however far the replay got
        for frame in replay.frames(prepare=fuser.prepare_frame):
            fuser.update(frame)
            stats.frames += 1
            xyz = frame.map_T_base.translation
            stats.ego_trace.append((frame.stamp_ns * 1e-9, float(xyz[0]), float(xyz[1])))
            if last_ns is None or frame.stamp_ns < last_ns:  # the first frame, or the clock was reset
                next_ns = frame.stamp_ns + period_ns
                prev = None
            else:
                elapsed_ns += frame.stamp_ns - last_ns
            last_ns = frame.stamp_ns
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
                progress(min(1.0, elapsed_ns / 1e9 / stats.duration_s))
            if len(pending) >= batch:
                st["replay_fusion"] += time.perf_counter() - t0
                yield from flush(pending)
                pending = []
                t0 = time.perf_counter()
        st["replay_fusion"] += time.perf_counter() - t0
        if pending:
            yield from flush(pending)
        yield from flush([])  # what is still in flight
        replay_issues = local.relabel_issues(replay.issues)  # naming the URLs, not the fetched copies
        stats.records = [issue_dict(i) for i in replay_issues]
        stats.issues = [f"{i.kind}: {i.message}" for i in replay_issues]
        why = replay.run_issues.skipped_summary("sweeps")
    if last_ns is None:
        raise LogError(f"the log has no usable lidar sweeps{': ' + why if why else ''}", where=log.name,
                       hint="check `mapcheck inspect LOG`")


def process_log(
    log: LogInput,
    predictor: StopLinePredictor,
    config: Config,
    snapshot_dir: Path,
    progress: Callable[[float], None] | None = None,
) -> LogResult:
    """Detections (map frame) of one log at ``validate.inference_hz``.

    A PNG snapshot per ``validate.snapshot_every_s`` of log time goes to ``snapshot_dir``, not into memory, so
    memory stays flat in log length.
    A log that cannot be replayed (LogError) gives a result with no frames and a ``log_unreadable`` issue, and
    one too short for an inference frame a ``no_inference_frame`` issue: the run goes on without them.
    """
    t_all = time.perf_counter()
    stats = ReplayStats()
    frames: list[FrameDetections] = []
    snaps: dict[int, Path] = {}
    snapshot_dir.mkdir(parents=True, exist_ok=True)
    issues: list[dict[str, Any]] = []
    snap_every_ns = int(float(config.get("validate", "snapshot_every_s")) * 1e9)
    last_snap_ns = -(1 << 62)
    try:
        for g, prob, segs in iter_predictions(log, predictor, config, stats, progress):
            t0 = time.perf_counter()
            pose = g.map_T_ego.to_se2()
            dets = tuple(s.transformed(pose, "map") for s in segs)
            frames.append(FrameDetections(log.name, g.stamp_ns, pose, dets, stats.stopped.pop(g.stamp_ns, ()),
                                          stats.moving.pop(g.stamp_ns, ())))
            if g.stamp_ns - last_snap_ns >= snap_every_ns:  # the store keeps one snapshot per this much log time
                snaps[g.stamp_ns] = snapshot_dir / f"{g.stamp_ns}.png"
                snaps[g.stamp_ns].write_bytes(snapshot_png(g, prob, segs))
                last_snap_ns = g.stamp_ns
            stats.stages_s["lines"] += time.perf_counter() - t0
    except LogError as exc:  # this log is skipped with its reason; the other logs go on
        frames, snaps = [], {}
        issues.append(make_issue("log_unreadable", exc.message))
    trace = np.asarray(stats.ego_trace, dtype=np.float64).reshape(-1, 3)
    if not frames and not issues:
        issues.append(no_frame_issue(len(trace), trace_span_s(trace), float(config.get("validate", "inference_hz"))))
    stages = dict(stats.stages_s)
    stages["total"] = time.perf_counter() - t_all
    return LogResult(log.name, log.sha256(), frames, snaps, stats.records + issues, stages, stats.duration_s,
                     ego_trace=trace, channels=channel_counts(stats))


def channel_counts(stats: ReplayStats) -> dict[str, int]:
    """The fuser's per-input frame counts of a prediction pass, every key present (zeros before any frame)."""
    return {k: int(stats.channels.get(k, 0)) for k in CHANNEL_INPUTS}


def trace_span_s(trace: FloatArray) -> float:
    """Seconds between the first and the last sweep of an ego trace (0 when empty)."""
    return float(trace[:, 0].max() - trace[:, 0].min()) if len(trace) else 0.0


def no_frame_issue(sweeps: int, span_s: float, inference_hz: float) -> dict[str, Any]:
    """The ``no_inference_frame`` issue of a log whose ``sweeps`` usable sweeps span ``span_s`` seconds."""
    return make_issue(
        "no_inference_frame",
        f"no inference frame: {sweeps} usable lidar sweeps over {span_s:.1f} s, and the first inference frame "
        f"comes {1.0 / inference_hz:.1f} s after the first sweep (validate.inference_hz = {inference_hz:g})",
    )
