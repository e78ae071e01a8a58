"""One log's result as a JSON-ready document and back (what the evidence store holds), checked on the way in.

The document holds the frames' detections (map frame), the ego poses, the vehicles stopped and moving, the
log's issues, stage times, duration and which inputs it supplied (``channels``: fusion's counts, so a store hit
reports the same channels); ``parse_result`` refuses (ValueError) a document of another shape, so a
damaged store entry is a miss.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from mapcheck.changes.evidence import FrameDetections
from mapcheck.detect.segments import Segment
from mapcheck.geo import SE2
from mapcheck.validate.process import LogResult, as_issue

T = TypeVar("T")


def _seg_json(s: Segment) -> list[float]:
    return [*s.p_start.tolist(), *s.p_end.tolist(), s.score]


def result_doc(res: LogResult) -> dict[str, Any]:
    """A log result as its JSON-ready document (what a store entry holds); snapshots are not in it."""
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
        "channels": None if res.channels is None else dict(res.channels),
    }


class _BadEntryError(ValueError):
    """A result document that is valid JSON but not of the shape ``result_doc`` writes."""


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


def _channels(v: object) -> dict[str, int] | None:
    """Stored channel counts (None: absent, as in a document written before they were recorded)."""
    if v is None:
        return None
    if not isinstance(v, dict) or not all(isinstance(k, str) and isinstance(n, int) and not isinstance(n, bool)
                                          for k, n in v.items()):
        raise _BadEntryError("channels is not an object of counts")
    return {str(k): int(n) for k, n in v.items()}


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
        channels=_channels(doc.get("channels")),
    )
