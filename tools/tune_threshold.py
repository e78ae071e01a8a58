"""Pick the segmentation threshold on validation towns (never the test towns): one prediction pass, many thresholds.

    .venv/bin/python tools/tune_threshold.py --model CKPT [--thresholds 0.5 0.6 ...] [--write-config T.toml]
        [--write-meta] LOG=MAP [LOG=MAP ...]

Prints the paper's table per threshold and the one with the best mean F1 over the five range bins; then the
best threshold of each range bin on its own, and the table of that per-range threshold (linear between the bins'
centres, ``mapcheck.detect.segments.threshold_map``). ``--write-meta`` stores the better of the two in the checkpoint's
``inference`` metadata (``threshold`` and, when the per-range one wins, ``threshold_by_range``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from mapcheck.config import Config
from mapcheck.detect.bins import BIN_EDGES_M
from mapcheck.detect.segments import Segment, Threshold, mask_to_segments, threshold_map
from mapcheck.evaluation.logs import EVAL_MAX_DIST_M, gt_segments_ego
from mapcheck.evaluation.metrics import RangeBinnedMetrics
from mapcheck.hdmap import load_map
from mapcheck.model.checkpoint import update_meta
from mapcheck.model.infer import Predictor
from mapcheck.validate.inputs import LogInput
from mapcheck.validate.process import ReplayStats, iter_predictions


def _score(frames: list[tuple[list[Segment], np.ndarray]], pred: Predictor, t: Threshold) -> RangeBinnedMetrics:
    m = RangeBinnedMetrics()
    for gt, prob in frames:
        segs = mask_to_segments(prob.astype(np.float32), pred.spec, t, 3, 1.0, 0.3, 8.0, 3.0)
        m.add_frame(gt, segs, max_dist_m=EVAL_MAX_DIST_M)
    return m


def _mean_f1(m: RangeBinnedMetrics) -> float:
    f1s = [b.f1 or 0.0 for b in m.bins()]
    return sum(f1s) / len(f1s)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("pairs", nargs="+", help="LOG=MAP")
    ap.add_argument("--model", required=True)
    ap.add_argument("--thresholds", type=float, nargs="+", default=[0.5, 0.6, 0.7, 0.8, 0.9])
    ap.add_argument("--write-config", type=Path, help="write a TOML config with [model] threshold = the best one")
    ap.add_argument("--write-meta", action="store_true", help="store the chosen threshold(s) in the checkpoint")
    args = ap.parse_args()
    cfg = Config.default()
    pred = Predictor(args.model, threads=2)
    frames: list[tuple[list[Segment], np.ndarray]] = []
    for pair in args.pairs:
        log, map_path = pair.split("=", 1)
        hd = load_map(map_path)
        for g, prob, _ in iter_predictions(LogInput((Path(log),)), pred, cfg, ReplayStats()):
            frames.append((gt_segments_ego(hd, g.map_T_ego.to_se2(), pred.spec), prob.astype(np.float16)))
    scalar = {t: _score(frames, pred, t) for t in args.thresholds}
    best, best_f1 = args.thresholds[0], -1.0
    for t, m in scalar.items():
        print(m.format_table(f"t={t:.2f}"))
        print(f"threshold {t:.2f}: mean F1 {_mean_f1(m):.3f}")
        if _mean_f1(m) > best_f1:
            best, best_f1 = t, _mean_f1(m)
    print(f"best threshold {best} (mean F1 {best_f1:.3f})")
    n_bins = len(BIN_EDGES_M) - 1
    centres = [0.5 * (BIN_EDGES_M[b] + BIN_EDGES_M[b + 1]) for b in range(n_bins)]
    per_bin = []
    for b in range(n_bins):
        # ties go to the higher threshold (fewer false positives for the same F1)
        per_bin.append(max(args.thresholds, key=lambda t: ((scalar[t].bins()[b].f1 or 0.0), t)))
    by_range = _score(frames, pred, threshold_map(pred.spec, centres, per_bin))
    print(by_range.format_table("per-range"))
    print(f"per-range thresholds {per_bin} at {centres} m: mean F1 {_mean_f1(by_range):.3f}")
    if args.write_config is not None:
        args.write_config.write_text(f"[model]\nthreshold = {best}\n", encoding="utf-8")
    if args.write_meta:
        towns = ", ".join(dict.fromkeys(Path(p.split("=", 1)[0]).parent.name for p in args.pairs))
        source = f"tools/tune_threshold.py on {towns}; thresholds {args.thresholds}"
        values: dict[str, object] = {"threshold": best, "threshold_source": source}
        if _mean_f1(by_range) > best_f1:
            values["threshold_by_range"] = {"range_m": centres, "threshold": per_bin}
            values["threshold_source"] = f"{source}; per-range mean F1 {_mean_f1(by_range):.3f} vs {best_f1:.3f}"
        else:
            values["threshold_by_range"] = None
        print(f"wrote {update_meta(args.model, 'inference', values)}")


if __name__ == "__main__":
    main()
