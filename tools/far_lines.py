"""List every view of a ground-truth stop line at 30-50 m in evaluation logs: matched or not, and what the grid held.

    .venv/bin/python tools/far_lines.py --model CKPT LOG=MAP [LOG=MAP ...]

Per view (one frame per second, as `mapcheck evaluate`): range, matched at the checkpoint's threshold, the
peak and the share > 0.5 of the probability on the line's cells, its angle in the ego frame, and the mean
intensity / markings on those cells with the share of cells that have any intensity (0 = nothing seen there,
e.g. occluded). Used to read the 40-50 m bin of docs/results.md.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from mapcheck.config import Config
from mapcheck.detect.association import associate
from mapcheck.detect.bins import segment_range_m
from mapcheck.detect.segments import segments_to_array
from mapcheck.evaluation.logs import EVAL_MAX_DIST_M, gt_segments_ego
from mapcheck.hdmap import load_map
from mapcheck.model.infer import Predictor
from mapcheck.validate.inputs import LogInput
from mapcheck.validate.process import ReplayStats, iter_predictions


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("pairs", nargs="+", help="LOG=MAP")
    ap.add_argument("--model", default=None)
    args = ap.parse_args()
    pred = Predictor(args.model, threads=2)
    cfg = Config.default()
    counts = {30: [0, 0], 40: [0, 0]}
    for pair in args.pairs:
        log, map_path = pair.split("=", 1)
        hd = load_map(map_path)
        for g, prob, segs in iter_predictions(LogInput((Path(log),)), pred, cfg, ReplayStats()):
            gt = gt_segments_ego(hd, g.map_T_ego.to_se2(), pred.spec)
            if not gt:
                continue
            res = associate(gt, segs, 8.0, 0.0, EVAL_MAX_DIST_M) if segs else None
            matched = {m.gt_index for m in res.matches} if res else set()
            rng = segment_range_m(segments_to_array(gt))
            for i, s in enumerate(gt):
                if not 30.0 <= rng[i] < 50.0:
                    continue
                cells = pred.spec.rasterize_lines([s.as_array()], 0.3).astype(bool)
                if not cells.any():
                    continue
                inten = g.channel("intensity")[cells]
                counts[30 if rng[i] < 40 else 40][0] += 1
                counts[30 if rng[i] < 40 else 40][1] += int(i in matched)
                print(
                    f"{Path(log).parent.name:14s} {Path(log).name:12s} t {g.stamp_ns / 1e9:8.1f} range {rng[i]:5.1f} "
                    f"matched {int(i in matched)} p_max {float(prob[cells].max()):.2f} "
                    f"p>0.5 {float(np.mean(prob[cells] > 0.5)):.2f} "
                    f"angle {abs(math.degrees(s.orientation_rad)) % 180:5.1f} intensity {float(inten.mean()):.2f} "
                    f"markings {float(g.channel('markings')[cells].mean()):.2f} seen {float(np.mean(inten > 0)):.2f} "
                    f"y {float(s.midpoint[1]):5.1f}"
                )
    for lo, (n, m) in counts.items():
        print(f"{lo}-{lo + 10} m: {n} views, {m} matched")


if __name__ == "__main__":
    main()
