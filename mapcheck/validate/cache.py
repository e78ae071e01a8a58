"""The per-log result cache: ``cache_dir/<key>/`` keyed by log, map, model and config digests.

A rerun after a crash, or with more logs, only processes what changed. An entry holds the frames' detections
(map frame), the ego poses and small PNG snapshots of grid and prediction; it is written atomically.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
from pathlib import Path

import numpy as np

from mapcheck.changes.evidence import FrameDetections
from mapcheck.detect.segments import Segment
from mapcheck.geo import SE2
from mapcheck.io import atomic_dir
from mapcheck.validate.process import LogResult

CACHE_VERSION = "5"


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
