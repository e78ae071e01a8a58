"""``mapcheck evaluate``: the paper's table on logs with a true map (the map's stop lines are ground truth)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from mapcheck.config import Config
from mapcheck.detect.segments import Segment
from mapcheck.evaluation.metrics import BinScores, RangeBinnedMetrics, bins_json, format_table
from mapcheck.evaluation.painted import (
    FAINT_VISIBILITY,
    chords,
    clip_lines_ego,
    is_faint,
    line_visibility,
    painted_lines,
)
from mapcheck.geo import SE2
from mapcheck.grid.spec import GridSpec
from mapcheck.hdmap import HDMap
from mapcheck.io import write_text_atomic
from mapcheck.model.api import StopLinePredictor
from mapcheck.report.channels import channel_presence
from mapcheck.typing import FloatArray
from mapcheck.validate.inputs import LogInput
from mapcheck.validate.process import ReplayStats, channel_counts, iter_predictions

EVAL_MAX_DIST_M = 2.0  # a match farther than this is not the same line (the paper leaves it unbounded)


def gt_segments_ego(hdmap: HDMap, map_T_ego: SE2, spec: GridSpec, min_length_m: float = 0.5) -> list[Segment]:
    """The map's stop lines in the ego frame, clipped to the grid; pieces shorter than ``min_length_m`` dropped."""
    ids, segs = chords(hdmap)
    return clip_lines_ego(list(zip(ids, segs, strict=True)), map_T_ego, spec, min_length_m)[0]


def _recall_only(bins: list[BinScores]) -> list[BinScores]:
    """Faint lines' bins: precision, F1 and n_pred do not apply (false alarms are not theirs)."""
    return [replace(b, precision=None, f1=None, n_pred=None) for b in bins]


@dataclass
class Evaluation:
    """The counts of both protocols over the evaluated logs.

    ``painted`` (the headline): the map's lines merged into painted lines; ``one_to_one``: every map line on
    its own (the paper's protocol; the top-level "bins" of the JSON and the rates ``--store`` keeps).
    ``painted_clear`` / ``painted_faint``: the painted protocol on the logs whose map has a world truth beside
    it, counting only lines with visibility >= / < ``FAINT_VISIBILITY`` (None without any such log).
    """

    one_to_one: RangeBinnedMetrics = field(default_factory=RangeBinnedMetrics)
    painted: RangeBinnedMetrics = field(default_factory=RangeBinnedMetrics)
    painted_clear: RangeBinnedMetrics | None = None
    painted_faint: RangeBinnedMetrics | None = None

    def merge(self, other: Evaluation) -> Evaluation:
        """Both logs' counts; neither input changes."""

        def both(a: RangeBinnedMetrics | None, b: RangeBinnedMetrics | None) -> RangeBinnedMetrics | None:
            return a if b is None else b if a is None else a.merge(b)

        return Evaluation(
            self.one_to_one.merge(other.one_to_one),
            self.painted.merge(other.painted),
            both(self.painted_clear, other.painted_clear),
            both(self.painted_faint, other.painted_faint),
        )

    def rows(self, name: str = "ours") -> dict[str, list[BinScores]]:
        """Table rows: painted (headline), one-to-one, and clear / faint where known."""
        out = {f"{name} painted": self.painted.bins(), f"{name} one-to-one": self.one_to_one.bins()}
        if self.painted_clear is not None and self.painted_faint is not None:
            out[f"{name} painted clear"] = self.painted_clear.bins()
            out[f"{name} painted faint"] = _recall_only(self.painted_faint.bins())
        return out

    def to_json(self, **extra: Any) -> dict[str, Any]:
        """{"bins": one-to-one bins, "headline": "painted", "protocols": {name: {"bins": ...}}, **extra}."""
        protocols: dict[str, Any] = {
            "painted": {"bins": bins_json(self.painted.bins()), "frames": self.painted.n_frames},
            "one_to_one": {"bins": bins_json(self.one_to_one.bins()), "frames": self.one_to_one.n_frames},
        }
        if self.painted_clear is not None and self.painted_faint is not None:
            common = {"min_visibility": FAINT_VISIBILITY, "frames": self.painted_clear.n_frames}
            protocols["painted_clear"] = {"bins": bins_json(self.painted_clear.bins()), **common}
            protocols["painted_faint"] = {"bins": bins_json(_recall_only(self.painted_faint.bins())), **common}
        return {"bins": bins_json(self.one_to_one.bins()), "headline": "painted", "protocols": protocols, **extra}

    def format_table(self, name: str = "ours") -> str:
        """Scores per protocol in the paper's layout, then the views and distinct lines behind each bin."""
        rows = self.rows(name)
        return format_table(rows, self.one_to_one.edges) + "\n\n" + format_table(rows, self.one_to_one.edges, "GL")


@dataclass(frozen=True)
class MapTruth:
    """A true map's ground truth for both protocols, prepared once per map (map frame)."""

    lines: list[tuple[str, FloatArray]]  # (id, chord) per stop line
    painted: list[tuple[str, FloatArray]]  # (id, chord) per painted line
    faint: dict[str, bool] | None  # painted id -> faint; None without a world truth

    @classmethod
    def of(cls, hdmap: HDMap) -> MapTruth:
        """Stop lines, painted lines and faint paint of ``hdmap`` (ids prefixed with its source: unique)."""
        ids, segs = chords(hdmap)
        lines = [(f"{hdmap.source}#{i}", seg) for i, seg in zip(ids, segs, strict=True)]
        paint = painted_lines(hdmap)
        painted = [(f"{hdmap.source}#p{pl.id}", pl.xy_m) for pl in paint]
        vis = line_visibility(hdmap)
        faint = None
        if vis is not None:
            faint = {k: is_faint(pl.members, vis) for (k, _), pl in zip(painted, paint, strict=True)}
        return cls(lines, painted, faint)


def add_frame(
    ev: Evaluation,
    truth: MapTruth,
    map_T_ego: SE2,
    spec: GridSpec,
    pred: Sequence[Segment],
    angle_thresh_deg: float,
    max_dist_m: float,
) -> None:
    """Count one frame's predictions (ego frame) under both protocols."""
    gt, ids = clip_lines_ego(truth.lines, map_T_ego, spec)
    ev.one_to_one.add_frame(gt, pred, angle_thresh_deg, max_dist_m=max_dist_m, gt_ids=ids)
    pgt, pids = clip_lines_ego(truth.painted, map_T_ego, spec)
    ev.painted.add_frame(pgt, pred, angle_thresh_deg, max_dist_m=max_dist_m, gt_ids=pids)
    if truth.faint is None:
        return
    faint = [truth.faint[str(k)] for k in pids]
    if ev.painted_clear is None or ev.painted_faint is None:
        ev.painted_clear, ev.painted_faint = RangeBinnedMetrics(), RangeBinnedMetrics()
    clear = [not f for f in faint]
    ev.painted_clear.add_frame(pgt, pred, angle_thresh_deg, max_dist_m=max_dist_m, gt_ids=pids, gt_counted=clear)
    ev.painted_faint.add_frame(
        pgt, pred, angle_thresh_deg, max_dist_m=max_dist_m, gt_ids=pids, gt_counted=faint, count_false_alarms=False
    )


def evaluate_logs(
    pairs: Sequence[tuple[LogInput, HDMap]],
    predictor: StopLinePredictor,
    config: Config,
    angle_thresh_deg: float = 8.0,
    max_dist_m: float = EVAL_MAX_DIST_M,
) -> tuple[Evaluation, list[dict[str, Any]]]:
    """Both protocols' counts over all logs (each with its true map) and a per-log summary."""
    total = Evaluation()
    per_log = []
    truths: dict[int, MapTruth] = {}
    for log, hdmap in pairs:
        if id(hdmap) not in truths:
            truths[id(hdmap)] = MapTruth.of(hdmap)
        truth = truths[id(hdmap)]
        ev = Evaluation()
        stats = ReplayStats()
        n = 0
        for g, _prob, segs in iter_predictions(log, predictor, config, stats):
            add_frame(ev, truth, g.map_T_ego.to_se2(), predictor.spec, segs, angle_thresh_deg, max_dist_m)
            n += 1
        total = total.merge(ev)
        per_log.append(
            {
                "log": log.name,
                "map": hdmap.source,
                "frames": n,
                "metrics": ev.one_to_one.to_json()["bins"],
                "painted": ev.painted.to_json()["bins"],
                "stop_lines": len(truth.lines),
                "painted_lines": len(truth.painted),
                "faint_truth": truth.faint is not None,
                "channels": channel_presence(channel_counts(stats), predictor.checkpoint.meta),  # report/channels.py
            }
        )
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
