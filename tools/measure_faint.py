"""Measure how often the model detects worn paint, per range bin, on simulated towns with known paint wear.

    .venv/bin/python tools/measure_faint.py TOWN_DIR [TOWN_DIR ...] [--model CKPT] [--work DIR]

Each TOWN_DIR holds world.json (paint visibility per stop line), map.osm (the true map) and drive*.mcap. Per range
bin it prints the match rate of worn lines (visibility < 0.3) and of intact ones, and their ratio: the
``faint_recall_factor`` of ``mapcheck.changes.DetectionRates``. Run it on validation towns, never on test towns.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from mapcheck.config import Config
from mapcheck.hdmap import load_map
from mapcheck.model.infer import Predictor
from mapcheck.validate.inputs import LogInput
from mapcheck.validate.process import process_log
from mapcheck.validate.run import accumulate


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("towns", nargs="+", type=Path)
    ap.add_argument("--model", default=None)
    ap.add_argument("--work", type=Path, default=Path("build/measure_faint"))
    a = ap.parse_args()
    cfg = Config.default()
    pred = Predictor(a.model, threads=2)
    rows: list[tuple[float, int, float, int]] = []
    for town in a.towns:
        vis = {s["id"]: float(s["visibility"]) for s in json.loads((town / "world.json").read_text())["stop_lines"]}
        hd = load_map(town / "map.osm")
        results = [process_log(LogInput((log,)), pred, cfg, a.work / town.name / log.stem)
                   for log in sorted(town.glob("drive*.mcap"))]
        acc = accumulate(hd, pred.spec, results, cfg)
        for sid, obs in acc.observations.items():
            for b in range(5):
                ob = [o for o in obs if o.bin == b]
                if len(ob) >= 5:
                    rows.append((vis.get(sid, 1.0), b, float(np.mean([o.matched for o in ob])), len(ob)))
    r = np.array(rows).reshape(-1, 4)
    factors = []
    for b in range(5):
        lo, hi = r[(r[:, 1] == b) & (r[:, 0] < 0.3)], r[(r[:, 1] == b) & (r[:, 0] >= 0.3)]
        rate_lo = float((lo[:, 2] * lo[:, 3]).sum() / max(lo[:, 3].sum(), 1.0))
        rate_hi = float((hi[:, 2] * hi[:, 3]).sum() / max(hi[:, 3].sum(), 1.0))
        factors.append(rate_lo / rate_hi if rate_hi > 0 else 0.0)
        print(f"bin {b}: worn lines {len(lo)} match rate {rate_lo:.3f}; intact lines {len(hi)} {rate_hi:.3f}; "
              f"ratio {factors[-1]:.2f}")
    print("faint_recall_factor per bin:", [round(f, 2) for f in factors])


if __name__ == "__main__":
    main()
