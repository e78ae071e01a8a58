"""Range-binned Precision / Recall / F1 / MAE over many frames, in the paper's table layout.

Per frame, all ground-truth and predicted lines (ego frame) are associated at once with Algorithm 1, then
counted in range bins (0-10, ..., 40-50 m). The *range* of a line is the distance from the ego origin (rear
axle, ground) to the closest point of the segment. A ground-truth line counts in the bin of its range, and so
do its match (TP, e, and one n_pred). An unmatched prediction (FP) counts in the bin of its own range. Lines
at or beyond the last edge are associated but not counted.

Per bin: Precision = TP / n_pred, Recall = TP / n_gt, F1 = 2PR / (P + R), MAE = e_total / TP (metres);
None where a denominator is 0. Given ground-truth ids, a bin also counts the distinct lines behind its n_gt
views (``n_lines``), so one line seen in many frames shows.
"""

from __future__ import annotations

import json
import math
from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mapcheck.detect.association import AssociationResult, associate
from mapcheck.detect.bins import BIN_EDGES_M, bin_index, segment_range_m
from mapcheck.detect.segments import Segment, segments_to_array
from mapcheck.errors import InputError


@dataclass(frozen=True)
class BinScores:
    """One bin's scores (fractions 0-1, MAE in metres); None where undefined or not reported."""

    range_m: tuple[float, float]
    precision: float | None
    recall: float | None
    f1: float | None
    mae_m: float | None
    n_gt: int | None = None
    n_pred: int | None = None
    n_lines: int | None = None  # distinct ground-truth lines behind n_gt (None: not tracked)


def _ratio(a: float, b: float) -> float | None:
    return a / b if b > 0 else None


class RangeBinnedMetrics:
    """Accumulates per-bin counts over frames: n_gt, n_pred, TP, FP and the summed distance error."""

    def __init__(self, edges: Sequence[float] = BIN_EDGES_M) -> None:
        e = tuple(float(v) for v in edges)
        if len(e) < 2 or any(not math.isfinite(v) for v in e) or any(b <= a for a, b in zip(e, e[1:], strict=False)):
            raise InputError(f"range bin edges must be finite and increasing, got {edges}")
        self.edges = e
        k = len(e) - 1
        self.n_gt = np.zeros(k, dtype=np.int64)
        self.n_pred = np.zeros(k, dtype=np.int64)
        self.n_tp = np.zeros(k, dtype=np.int64)
        self.n_fp = np.zeros(k, dtype=np.int64)
        self.e_total_m = np.zeros(k, dtype=np.float64)
        self.n_frames = 0
        self.line_ids: list[set[str]] | None = None  # per bin, once add_frame is given gt_ids

    def add_frame(
        self,
        gt_segments_ego: Sequence[Segment],
        pred_segments_ego: Sequence[Segment],
        angle_thresh_deg: float = 8.0,
        margin_m: float = 0.0,
        max_dist_m: float = math.inf,
        gt_ids: Sequence[Hashable] | None = None,
        gt_counted: Sequence[bool] | None = None,
        count_false_alarms: bool = True,
    ) -> AssociationResult:
        """Associate one frame's lines (ego frame) with Algorithm 1 and count them; returns the association.

        ``max_dist_m`` = inf is the paper's Algorithm 1 (any overlapping, aligned prediction can match).
        ``gt_ids`` (one per ground-truth line) are counted per bin as distinct lines. A ground-truth line whose
        ``gt_counted`` is False takes part in the association but is not counted, nor is its match (e.g. faint
        paint, scored apart); ``count_false_alarms=False`` leaves unmatched predictions out.
        """
        for s in (*gt_segments_ego, *pred_segments_ego):
            if s.frame != "ego":
                raise InputError(f"add_frame needs ego-frame segments, got frame {s.frame!r}")
        for name, v in (("gt_ids", gt_ids), ("gt_counted", gt_counted)):
            if v is not None and len(v) != len(gt_segments_ego):
                raise InputError(f"{name} has {len(v)} entries for {len(gt_segments_ego)} ground-truth lines")
        res = associate(gt_segments_ego, pred_segments_ego, angle_thresh_deg, margin_m, max_dist_m)
        k = len(self.edges) - 1
        gt_bin = bin_index(segment_range_m(segments_to_array(gt_segments_ego)), self.edges)
        if gt_counted is not None:
            gt_bin = np.where(np.asarray(gt_counted, dtype=bool), gt_bin, -1)
        pred_bin = bin_index(segment_range_m(segments_to_array(pred_segments_ego)), self.edges)
        self.n_gt += np.bincount(gt_bin[gt_bin >= 0], minlength=k)
        if gt_ids is not None:
            self.line_ids = self.line_ids if self.line_ids is not None else [set() for _ in range(k)]
            for i, b in enumerate(gt_bin.tolist()):
                if b >= 0:
                    self.line_ids[b].add(str(gt_ids[i]))
        for mt in res.matches:
            b = int(gt_bin[mt.gt_index])
            if b >= 0:
                self.n_tp[b] += 1
                self.n_pred[b] += 1
                self.e_total_m[b] += mt.distance_m
        fp = pred_bin[list(res.unmatched_pred)] if res.unmatched_pred and count_false_alarms else np.zeros(0, int)
        fp_counts = np.bincount(fp[fp >= 0], minlength=k)
        self.n_fp += fp_counts
        self.n_pred += fp_counts
        self.n_frames += 1
        return res

    def merge(self, other: RangeBinnedMetrics) -> RangeBinnedMetrics:
        """A new accumulator with the counts of both (same bin edges); neither input changes."""
        if other.edges != self.edges:
            raise InputError(f"cannot merge metrics with bin edges {self.edges} and {other.edges}")
        out = RangeBinnedMetrics(self.edges)
        for name in ("n_gt", "n_pred", "n_tp", "n_fp", "e_total_m"):
            setattr(out, name, getattr(self, name) + getattr(other, name))
        out.n_frames = self.n_frames + other.n_frames
        if self.line_ids is not None or other.line_ids is not None:
            k = len(self.edges) - 1
            a, b = self.line_ids or [set() for _ in range(k)], other.line_ids or [set() for _ in range(k)]
            out.line_ids = [x | y for x, y in zip(a, b, strict=True)]
        return out

    def bins(self) -> list[BinScores]:
        """Scores per bin."""
        out = []
        for b in range(len(self.edges) - 1):
            tp = float(self.n_tp[b])
            p, r = _ratio(tp, float(self.n_pred[b])), _ratio(tp, float(self.n_gt[b]))
            f1 = None if p is None or r is None else (2 * p * r / (p + r) if p + r > 0 else 0.0)
            rng = (self.edges[b], self.edges[b + 1])
            n_lines = None if self.line_ids is None else len(self.line_ids[b])
            mae = _ratio(float(self.e_total_m[b]), tp)
            out.append(BinScores(rng, p, r, f1, mae, int(self.n_gt[b]), int(self.n_pred[b]), n_lines))
        return out

    def to_json(self, **extra: Any) -> dict[str, Any]:
        """The DESIGN.md JSON shape, plus any ``extra`` top-level keys (e.g. model, logs).

        {"bins": [{"range_m": [0, 10], "precision", "recall", "f1", "mae_m", "n_gt", "n_pred"}, ...]}, each bin
        with "n_lines" too when ground-truth ids were given.
        """
        return {"bins": bins_json(self.bins()), **extra}

    def counts(self) -> dict[str, Any]:
        """The raw counts (lossless; ``from_counts`` restores them)."""
        out: dict[str, Any] = {
            "edges_m": list(self.edges),
            "n_frames": self.n_frames,
            "n_gt": self.n_gt.tolist(),
            "n_pred": self.n_pred.tolist(),
            "n_tp": self.n_tp.tolist(),
            "n_fp": self.n_fp.tolist(),
            "e_total_m": self.e_total_m.tolist(),
        }
        if self.line_ids is not None:
            out["line_ids"] = [sorted(ids) for ids in self.line_ids]
        return out

    @classmethod
    def from_counts(cls, data: Mapping[str, Any]) -> RangeBinnedMetrics:
        """Inverse of ``counts``."""
        out = cls(data["edges_m"])
        k = len(out.edges) - 1
        for name in ("n_gt", "n_pred", "n_tp", "n_fp"):
            setattr(out, name, _vec(data[name], k, np.int64, name))
        out.e_total_m = _vec(data["e_total_m"], k, np.float64, "e_total_m")
        out.n_frames = int(data.get("n_frames", 0))
        if data.get("line_ids") is not None:
            if len(data["line_ids"]) != k:
                raise InputError(f"metrics counts line_ids must have {k} entries, got {len(data['line_ids'])}")
            out.line_ids = [{str(i) for i in ids} for ids in data["line_ids"]]
        return out

    def format_table(self, name: str = "ours") -> str:
        """A one-row table of these counts in the paper's layout."""
        return format_table({name: self.bins()}, self.edges)


def bins_json(bins: Sequence[BinScores]) -> list[dict[str, Any]]:
    """The JSON of per-bin scores; "n_lines" only where it was tracked."""
    out = []
    for s in bins:
        d: dict[str, Any] = {
            "range_m": [_num(s.range_m[0]), _num(s.range_m[1])],
            "precision": s.precision,
            "recall": s.recall,
            "f1": s.f1,
            "mae_m": s.mae_m,
            "n_gt": s.n_gt,
            "n_pred": s.n_pred,
        }
        if s.n_lines is not None:
            d["n_lines"] = s.n_lines
        out.append(d)
    return out


def _vec(v: Any, k: int, dtype: Any, name: str) -> Any:
    a = np.asarray(v, dtype=dtype)
    if a.shape != (k,):
        raise InputError(f"metrics counts {name} must have {k} entries, got shape {a.shape}")
    return a


def _num(v: float) -> float | int:
    return int(v) if float(v).is_integer() else v


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{100.0 * v:.1f}"


def _m(v: float | None) -> str:
    return "-" if v is None else f"{v:.2f}"


def _int(v: int | None) -> str:
    return "-" if v is None else str(v)


def format_table(
    rows: Mapping[str, Sequence[BinScores]], edges: Sequence[float] = BIN_EDGES_M, columns: str = "PRFM"
) -> str:
    """The paper's table: one row per method, Pr. Rec. F1 (percent, one decimal) and MAE (m) per range bin.

    ``columns`` picks the per-bin columns from P, R, F, M (the leave-one-out table uses "FM"), and the counts
    G (ground-truth views, n_gt) and L (distinct ground-truth lines, n_lines).
    """
    heads = {"P": "Pr.", "R": "Rec.", "F": "F1", "M": "MAE", "G": "views", "L": "lines"}
    cw, nb = 6, len(edges) - 1
    name_w = max([8, *(len(n) for n in rows)]) + 1
    group_w = cw * len(columns)
    line1 = "Distance".ljust(name_w) + " | ".join(
        f"{_num(edges[b])}-{_num(edges[b + 1])} m".center(group_w) for b in range(nb)
    )
    line2 = " " * name_w + " | ".join("".join(heads[c].rjust(cw) for c in columns) for _ in range(nb))
    out = [line1.rstrip(), line2, "-" * len(line2)]
    for name, bins in rows.items():
        if len(bins) != nb:
            raise InputError(f"row {name!r} has {len(bins)} bins, the table {nb}")
        cells = []
        for s in bins:
            vals = {
                "P": _pct(s.precision), "R": _pct(s.recall), "F": _pct(s.f1), "M": _m(s.mae_m),
                "G": _int(s.n_gt), "L": _int(s.n_lines),
            }
            cells.append("".join(vals[c].rjust(cw) for c in columns))
        out.append(name.ljust(name_w) + " | ".join(cells))
    return "\n".join(out)


def dumps(data: Mapping[str, Any]) -> str:
    """JSON text of ``to_json`` output (stable key order, NaN rejected)."""
    return json.dumps(data, indent=2, allow_nan=False)
