"""``mapcheck evaluate``: the paper's table on logs with a true map (the map's stop lines are ground truth)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from shapely.geometry import LineString, box

from mapcheck.config import Config
from mapcheck.detect.segments import Segment
from mapcheck.evaluation.metrics import RangeBinnedMetrics
from mapcheck.geo import SE2
from mapcheck.grid.spec import GridSpec
from mapcheck.hdmap import HDMap
from mapcheck.io import write_text_atomic
from mapcheck.model.api import StopLinePredictor
from mapcheck.validate.inputs import LogInput
from mapcheck.validate.process import ReplayStats, iter_predictions

EVAL_MAX_DIST_M = 2.0  # a match farther than this is not the same line (the paper leaves it unbounded)


def gt_segments_ego(hdmap: HDMap, map_T_ego: SE2, spec: GridSpec, min_length_m: float = 0.5) -> list[Segment]:
    """The map's stop lines in the ego frame, clipped to the grid; pieces shorter than ``min_length_m`` dropped."""
    ego_T_map = map_T_ego.inverse()
    rect = box(-spec.behind_m, -spec.side_m, spec.ahead_m, spec.side_m)
    out = []
    for sl in hdmap.stop_line_list():
        chord = ego_T_map.apply(sl.xy_m[[0, -1]])
        piece = LineString(chord).intersection(rect)
        if piece.is_empty or piece.length < min_length_m or piece.geom_type != "LineString":
            continue
        c = np.asarray(piece.coords)
        out.append(Segment(c[0], c[-1], frame="ego"))
    return out


def evaluate_logs(
    pairs: Sequence[tuple[LogInput, HDMap]],
    predictor: StopLinePredictor,
    config: Config,
    angle_thresh_deg: float = 8.0,
    max_dist_m: float = EVAL_MAX_DIST_M,
) -> tuple[RangeBinnedMetrics, list[dict[str, Any]]]:
    """Metrics over all logs (each with its true map) and a per-log summary."""
    total = RangeBinnedMetrics()
    per_log = []
    for log, hdmap in pairs:
        m = RangeBinnedMetrics()
        stats = ReplayStats()
        n = 0
        for g, _prob, segs in iter_predictions(log, predictor, config, stats):
            gt = gt_segments_ego(hdmap, g.map_T_ego.to_se2(), predictor.spec)
            m.add_frame(gt, segs, angle_thresh_deg=angle_thresh_deg, max_dist_m=max_dist_m)
            n += 1
        total = total.merge(m)
        per_log.append({"log": log.name, "map": hdmap.source, "frames": n, "metrics": m.to_json()["bins"]})
    return total, per_log


def store_rates(checkpoint_json: Path, metrics: dict[str, Any]) -> None:
    """Write the measured per-bin metrics into a checkpoint's metadata (``metrics.range_bins``)."""
    meta = json.loads(checkpoint_json.read_text(encoding="utf-8"))
    meta.setdefault("metrics", {})["range_bins"] = metrics["bins"]
    # Maps by their last two path parts (town folder and file): a checkpoint names no machine paths.
    meta["metrics"]["evaluation_logs"] = [
        {**e, "map": "/".join(Path(str(e["map"])).parts[-2:])} if "map" in e else e for e in metrics.get("logs", [])
    ]
    write_text_atomic(checkpoint_json, json.dumps(meta, indent=2, sort_keys=True) + "\n")
