"""Pick the segmentation threshold on validation towns (never the test towns): one prediction pass, many thresholds.

    .venv/bin/python tools/tune_threshold.py --model CKPT LOG=MAP [LOG=MAP ...] [--thresholds 0.5 0.6 ...]

Prints the paper's table per threshold and the one with the best mean F1 over the five range bins.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from mapcheck.config import Config
from mapcheck.evaluate import RangeBinnedMetrics
from mapcheck.evaluate_logs import EVAL_MAX_DIST_M, gt_segments_ego
from mapcheck.hdmap import load_map
from mapcheck.lines import mask_to_segments
from mapcheck.model.infer import Predictor
from mapcheck.pipeline import LogInput, ReplayStats, iter_predictions


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("pairs", nargs="+", help="LOG=MAP")
    ap.add_argument("--model", required=True)
    ap.add_argument("--thresholds", type=float, nargs="+", default=[0.5, 0.6, 0.7, 0.8, 0.9])
    ap.add_argument("--write-config", type=Path, help="write a TOML config with [model] threshold = the best one")
    args = ap.parse_args()
    cfg = Config.default()
    pred = Predictor(args.model, threads=2)
    metrics = {t: RangeBinnedMetrics() for t in args.thresholds}
    for pair in args.pairs:
        log, map_path = pair.split("=", 1)
        hd = load_map(map_path)
        for g, prob, _ in iter_predictions(LogInput((Path(log),)), pred, cfg, ReplayStats()):
            gt = gt_segments_ego(hd, g.map_T_ego.to_se2(), pred.spec)
            for t, m in metrics.items():
                segs = mask_to_segments(prob, pred.spec, t, 3, 1.0, 0.3, 8.0, 3.0)
                m.add_frame(gt, segs, max_dist_m=EVAL_MAX_DIST_M)
    best, best_f1 = None, -1.0
    for t, m in metrics.items():
        f1s = [b.f1 or 0.0 for b in m.bins()]
        mean = sum(f1s) / len(f1s)
        print(m.format_table(f"t={t:.2f}"))
        print(f"threshold {t:.2f}: mean F1 {mean:.3f}")
        if mean > best_f1:
            best, best_f1 = t, mean
    print(f"best threshold {best} (mean F1 {best_f1:.3f})")
    if args.write_config is not None:
        args.write_config.write_text(f"[model]\nthreshold = {best}\n", encoding="utf-8")


if __name__ == "__main__":
    main()
