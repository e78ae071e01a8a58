"""Range-binned Precision / Recall / F1 / MAE over many frames, in the paper's table layout.

Per frame, all ground-truth and predicted lines (ego frame) are associated at once with Algorithm 1, then
counted in range bins (0-10, ..., 40-50 m). The *range* of a line is the distance from the ego origin (rear
axle, ground) to the closest point of the segment. A ground-truth line counts in the bin of its range, and so
do its match (TP, e, and one n_pred). An unmatched prediction (FP) counts in the bin of its own range. Lines
at or beyond the last edge are associated but not counted.

Per bin: Precision = TP / n_pred, Recall = TP / n_gt, F1 = 2PR / (P + R), MAE = e_total / TP (metres);
None where a denominator is 0.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mapcheck.associate import AssociationResult, associate
from mapcheck.errors import InputError
from mapcheck.lines import Segment, segments_to_array
from mapcheck.typing import FloatArray, IntArray

BIN_EDGES_M: tuple[float, ...] = (0.0, 10.0, 20.0, 30.0, 40.0, 50.0)


def segment_range_m(arr: FloatArray) -> FloatArray:
    """(N,) distance from the origin to the closest point of each (N, 2, 2) segment."""
    a, b = arr[:, 0], arr[:, 1]
    d = b - a
    dd = np.einsum("nk,nk->n", d, d)
    t = np.clip(np.where(dd > 0, -np.einsum("nk,nk->n", a, d) / np.where(dd > 0, dd, 1.0), 0.0), 0.0, 1.0)
    c = a + t[:, None] * d
    return np.asarray(np.hypot(c[:, 0], c[:, 1]), dtype=np.float64)


def bin_index(range_m: FloatArray, edges: Sequence[float] = BIN_EDGES_M) -> IntArray:
    """(N,) bin of each range (bins are [e_k, e_k+1)); -1 outside all bins."""
    e = np.asarray(edges, dtype=np.float64)
    idx = np.searchsorted(e, np.asarray(range_m, dtype=np.float64), side="right") - 1
    return np.where((idx >= 0) & (idx < len(e) - 1), idx, -1).astype(np.int64)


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

    def add_frame(
        self,
        gt_segments_ego: Sequence[Segment],
        pred_segments_ego: Sequence[Segment],
        angle_thresh_deg: float = 8.0,
        margin_m: float = 0.0,
        max_dist_m: float = math.inf,
    ) -> AssociationResult:
        """Associate one frame's lines (ego frame) with Algorithm 1 and count them; returns the association.

        ``max_dist_m`` = inf is the paper's Algorithm 1 (any overlapping, aligned prediction can match).
        """
        for s in (*gt_segments_ego, *pred_segments_ego):
            if s.frame != "ego":
                raise InputError(f"add_frame needs ego-frame segments, got frame {s.frame!r}")
        res = associate(gt_segments_ego, pred_segments_ego, angle_thresh_deg, margin_m, max_dist_m)
        k = len(self.edges) - 1
        gt_bin = bin_index(segment_range_m(segments_to_array(gt_segments_ego)), self.edges)
        pred_bin = bin_index(segment_range_m(segments_to_array(pred_segments_ego)), self.edges)
        self.n_gt += np.bincount(gt_bin[gt_bin >= 0], minlength=k)
        for mt in res.matches:
            b = int(gt_bin[mt.gt_index])
            if b >= 0:
                self.n_tp[b] += 1
                self.n_pred[b] += 1
                self.e_total_m[b] += mt.distance_m
        fp = pred_bin[list(res.unmatched_pred)] if res.unmatched_pred else np.zeros(0, dtype=np.int64)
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
        return out

    def bins(self) -> list[BinScores]:
        """Scores per bin."""
        out = []
        for b in range(len(self.edges) - 1):
            tp = float(self.n_tp[b])
            p, r = _ratio(tp, float(self.n_pred[b])), _ratio(tp, float(self.n_gt[b]))
            f1 = None if p is None or r is None else (2 * p * r / (p + r) if p + r > 0 else 0.0)
            rng = (self.edges[b], self.edges[b + 1])
            out.append(
                BinScores(rng, p, r, f1, _ratio(float(self.e_total_m[b]), tp), int(self.n_gt[b]), int(self.n_pred[b]))
            )
        return out

    def to_json(self, **extra: Any) -> dict[str, Any]:
        """The DESIGN.md JSON shape, plus any ``extra`` top-level keys (e.g. model, logs).

        {"bins": [{"range_m": [0, 10], "precision", "recall", "f1", "mae_m", "n_gt", "n_pred"}, ...]}
        """
        bins = [
            {
                "range_m": [_num(s.range_m[0]), _num(s.range_m[1])],
                "precision": s.precision,
                "recall": s.recall,
                "f1": s.f1,
                "mae_m": s.mae_m,
                "n_gt": s.n_gt,
                "n_pred": s.n_pred,
            }
            for s in self.bins()
        ]
        return {"bins": bins, **extra}

    def counts(self) -> dict[str, Any]:
        """The raw counts (lossless; ``from_counts`` restores them)."""
        return {
            "edges_m": list(self.edges),
            "n_frames": self.n_frames,
            "n_gt": self.n_gt.tolist(),
            "n_pred": self.n_pred.tolist(),
            "n_tp": self.n_tp.tolist(),
            "n_fp": self.n_fp.tolist(),
            "e_total_m": self.e_total_m.tolist(),
        }

    @classmethod
    def from_counts(cls, data: Mapping[str, Any]) -> RangeBinnedMetrics:
        """Inverse of ``counts``."""
        out = cls(data["edges_m"])
        k = len(out.edges) - 1
        for name in ("n_gt", "n_pred", "n_tp", "n_fp"):
            setattr(out, name, _vec(data[name], k, np.int64, name))
        out.e_total_m = _vec(data["e_total_m"], k, np.float64, "e_total_m")
        out.n_frames = int(data.get("n_frames", 0))
        return out

    def format_table(self, name: str = "ours") -> str:
        """A one-row table of these counts in the paper's layout."""
        return format_table({name: self.bins()}, self.edges)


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


def format_table(
    rows: Mapping[str, Sequence[BinScores]], edges: Sequence[float] = BIN_EDGES_M, columns: str = "PRFM"
) -> str:
    """The paper's table: one row per method, Pr. Rec. F1 (percent, one decimal) and MAE (m) per range bin.

    ``columns`` picks the per-bin columns from P, R, F, M (the leave-one-out table uses "FM").
    """
    heads = {"P": "Pr.", "R": "Rec.", "F": "F1", "M": "MAE"}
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
            vals = {"P": _pct(s.precision), "R": _pct(s.recall), "F": _pct(s.f1), "M": _m(s.mae_m)}
            cells.append("".join(vals[c].rjust(cw) for c in columns))
        out.append(name.ljust(name_w) + " | ".join(cells))
    return "\n".join(out)


def _row(values: Sequence[float | None]) -> tuple[BinScores, ...]:
    """Paper numbers, flattened per bin as (P%, R%, F1%, MAE m) -> BinScores in fractions."""
    out = []
    for b in range(5):
        p, r, f, e = values[4 * b : 4 * b + 4]
        out.append(
            BinScores(
                (BIN_EDGES_M[b], BIN_EDGES_M[b + 1]),
                None if p is None else round(p / 100.0, 6),
                None if r is None else round(r / 100.0, 6),
                None if f is None else round(f / 100.0, 6),
                e,
            )
        )
    return tuple(out)


def _fm_row(values: Sequence[float]) -> tuple[BinScores, ...]:
    """Leave-one-out rows report only (F1%, MAE m) per bin."""
    flat: list[float | None] = []
    for b in range(5):
        flat += [None, None, values[2 * b], values[2 * b + 1]]
    return _row(flat)


# The paper's three tables, transcribed from the .tex (fractions 0-1, MAE in metres; bins 0-10 ... 40-50 m).
PAPER_TABLES: dict[str, dict[str, tuple[BinScores, ...]]] = {
    "joint_learning": {
        "S": _row(
            [
                85.5,
                74.9,
                80.0,
                0.32,
                83.7,
                67.3,
                74.7,
                0.48,
                82.7,
                63.8,
                72.0,
                0.48,
                74.5,
                57.8,
                65.2,
                0.54,
                67.3,
                51.4,
                58.3,
                0.72,
            ]
        ),  # fmt: skip
        "S+E": _row(
            [
                93.4,
                75.9,
                83.8,
                0.29,
                80.9,
                71.5,
                76.0,
                0.34,
                81.0,
                70.7,
                75.5,
                0.56,
                71.8,
                63.7,
                67.4,
                0.57,
                67.5,
                51.6,
                58.6,
                0.66,
            ]
        ),  # fmt: skip
        "S+D": _row(
            [
                93.7,
                77.4,
                84.8,
                0.36,
                81.3,
                73.5,
                77.2,
                0.30,
                82.0,
                71.3,
                76.3,
                0.48,
                67.7,
                58.8,
                63.0,
                0.52,
                62.7,
                45.9,
                53.8,
                0.62,
            ]
        ),  # fmt: skip
        "S+E+D": _row(
            [
                94.1,
                79.4,
                86.1,
                0.26,
                83.8,
                77.4,
                80.6,
                0.28,
                80.1,
                72.1,
                76.0,
                0.47,
                74.7,
                66.0,
                70.1,
                0.48,
                62.8,
                56.2,
                60.3,
                0.54,
            ]
        ),  # fmt: skip
    },
    "single_sensor": {
        "GM-only": _row(
            [
                82.3,
                69.0,
                75.1,
                0.54,
                78.5,
                65.8,
                71.6,
                0.42,
                75.5,
                46.8,
                57.8,
                0.76,
                55.6,
                29.8,
                38.9,
                0.99,
                27.1,
                22.1,
                24.3,
                1.34,
            ]
        ),  # fmt: skip
        "LI-only": _row(
            [
                85.1,
                65.1,
                73.9,
                0.32,
                83.1,
                64.2,
                72.0,
                0.35,
                86.1,
                64.0,
                71.3,
                0.49,
                74.5,
                57.8,
                65.1,
                0.50,
                62.5,
                39.5,
                48.4,
                0.45,
            ]
        ),  # fmt: skip
    },
    "leave_one_out": {
        "all-ELE": _fm_row([80.4, 0.32, 79.4, 0.36, 75.2, 0.42, 67.5, 0.53, 55.0, 0.57]),
        "all-LI": _fm_row([81.7, 0.50, 80.0, 0.56, 66.8, 0.74, 61.9, 0.89, 48.3, 0.91]),
        "all-GM": _fm_row([81.9, 0.32, 76.6, 0.30, 71.7, 0.45, 69.6, 0.50, 58.7, 0.50]),
        "all-OCC": _fm_row([82.2, 0.29, 81.4, 0.28, 72.7, 0.50, 67.2, 0.44, 44.7, 0.56]),
        "all-SEM": _fm_row([84.9, 0.30, 78.7, 0.34, 75.3, 0.49, 67.3, 0.56, 59.6, 0.53]),
        "all-TH": _fm_row([81.8, 0.34, 77.8, 0.34, 75.6, 0.37, 69.5, 0.58, 55.4, 0.54]),
    },
}


def paper_table(name: str) -> str:
    """One of the paper's tables (``joint_learning``, ``single_sensor``, ``leave_one_out``) formatted."""
    if name not in PAPER_TABLES:
        raise InputError(f"unknown paper table {name!r}", hint=f"choose one of {', '.join(PAPER_TABLES)}")
    return format_table(PAPER_TABLES[name], columns="FM" if name == "leave_one_out" else "PRFM")


def dumps(data: Mapping[str, Any]) -> str:
    """JSON text of ``to_json`` output (stable key order, NaN rejected)."""
    return json.dumps(data, indent=2, allow_nan=False)
