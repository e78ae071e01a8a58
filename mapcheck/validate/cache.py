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
from typing import Any, TypeVar

import numpy as np

from mapcheck.changes.evidence import FrameDetections
from mapcheck.detect.segments import Segment
from mapcheck.geo import SE2
from mapcheck.io import atomic_dir
from mapcheck.validate.process import LogResult, as_issue

CACHE_VERSION = "5"
T = TypeVar("T")


def cache_key(log_sha: str, map_sha: str, model_sha: str, config_hash: str) -> str:
    """The cache key of one log's result."""
    return hashlib.sha256(f"{CACHE_VERSION}|{log_sha}|{map_sha}|{model_sha}|{config_hash}".encode()).hexdigest()[:32]


def _seg_json(s: Segment) -> list[float]:
    return [*s.p_start.tolist(), *s.p_end.tolist(), s.score]


def staging_dir(cache_dir: Path, key: str) -> Path:
    """Where a log's snapshots are written while it is processed (moved into the entry by ``save_cached``)."""
    return cache_dir / f".{key}.staging"


def result_doc(res: LogResult) -> dict[str, Any]:
    """A log result as the JSON document of a cache entry (result.json); snapshots are not in it."""
    return {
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


def save_cached(cache_dir: Path, key: str, res: LogResult) -> LogResult:
    """Store a log result atomically; its snapshot files move into the entry. Returns it with the new paths."""
    with atomic_dir(cache_dir / key) as tmp:
        doc = result_doc(res)
        (tmp / "result.json").write_text(json.dumps(doc), encoding="utf-8")
        snap_dir = tmp / "snapshots"
        snap_dir.mkdir()
        for png in res.snapshots.values():
            os.replace(png, snap_dir / png.name)
    shutil.rmtree(staging_dir(cache_dir, key), ignore_errors=True)
    final = cache_dir / key / "snapshots"
    return dataclasses.replace(res, snapshots={s: final / p.name for s, p in res.snapshots.items()})


class _BadEntryError(ValueError):
    """A result.json that is valid JSON but not of the shape ``save_cached`` writes."""


def _num(v: object) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise _BadEntryError(f"{v!r} is not a number")
    return float(v)


def _nums(v: object, n: int) -> list[float]:
    if not isinstance(v, list) or len(v) != n:
        raise _BadEntryError(f"{v!r} is not {n} numbers")
    return [_num(x) for x in v]


def _rows(v: object, n: int) -> list[list[float]]:
    """A list of rows of ``n`` numbers each."""
    if not isinstance(v, list):
        raise _BadEntryError(f"{v!r} is not a list")
    return [_nums(r, n) for r in v]


def _get(doc: dict[str, Any], key: str, typ: type[T]) -> T:
    v = doc.get(key)
    if not isinstance(v, typ) or isinstance(v, bool):
        raise _BadEntryError(f"{key!r} is not a {typ.__name__}")
    return v


def _frame(log: str, f: object) -> FrameDetections:
    if not isinstance(f, dict):
        raise _BadEntryError("a frame is not an object")
    dets = _rows(f.get("detections"), 5)
    return FrameDetections(
        log,
        _get(f, "stamp_ns", int),
        SE2(*_nums(f.get("pose"), 3)),
        tuple(Segment(np.array(d[:2]), np.array(d[2:4]), frame="map", score=d[4]) for d in dets),
        tuple((a, b, c) for a, b, c in _rows(f.get("stopped", []), 3)),
        tuple((i, x, y, vx, vy) for i, x, y, vx, vy in _rows(f.get("moving", []), 5)),
    )


def _parse(doc: object, cache_dir: Path, key: str) -> LogResult:
    """The LogResult of a cache entry's result.json (its snapshots from the entry's folder)."""
    snaps = {int(q.stem): q for q in sorted((cache_dir / key / "snapshots").glob("*.png")) if q.stem.isdigit()}
    return parse_result(doc, snaps)


def parse_result(doc: object, snapshots: dict[int, Path]) -> LogResult:
    """The LogResult of a result document; a ValueError (_BadEntryError, Segment's, SE2's) when mis-shaped."""
    if not isinstance(doc, dict):
        raise _BadEntryError("the top level is not an object")
    log, issues, stages = _get(doc, "log", str), _get(doc, "issues", list), _get(doc, "stages_s", dict)
    # issues are objects; a string is an issue cached before they were structured (as_issue converts it)
    if not all(isinstance(i, str | dict) for i in issues) or not all(isinstance(k, str) for k in stages):
        raise _BadEntryError("issues or stages_s hold the wrong types")
    return LogResult(
        log,
        _get(doc, "sha256", str),
        [_frame(log, f) for f in _get(doc, "frames", list)],
        dict(snapshots),
        [as_issue(i) for i in issues],
        {k: _num(v) for k, v in stages.items()},
        _num(doc.get("log_duration_s")),
        cached=True,
        ego_trace=np.asarray(_rows(doc.get("ego_trace", []), 3), dtype=np.float64).reshape(-1, 3),
    )


def load_cached(cache_dir: Path, key: str) -> LogResult | None:
    """A cached result, or None (a miss, so the log is processed again) when absent, unreadable or mis-shaped."""
    p = cache_dir / key / "result.json"
    if not p.is_file():
        return None
    try:
        return _parse(json.loads(p.read_text(encoding="utf-8")), cache_dir, key)
    except (OSError, ValueError, RecursionError):  # json, _BadEntryError, Segment/SE2 refusals are ValueErrors
        return None
