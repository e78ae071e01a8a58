"""Per-range offsets of the detections behind each "moved" finding of a bench_changes town.

    .venv/bin/python tools/moved_offsets.py build/bench_changes3/irregular_47 [--model CKPT]

Re-decides the town from its per-log cache (run `benchmarks/bench_changes.py` first) and prints, for every
moved finding, the offset `decide` fitted and, per 10 m range bin, how many consistent detections it used and
their perpendicular offsets at the map line's centre (median, min, max): whether a moved line's position error
comes from far-range detections or from all of them (docs/results.md, change detection).
"""

from __future__ import annotations

import argparse
import importlib
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from mapcheck.validate.inputs import LogInput
from mapcheck.validate.run import validate


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("town", type=Path)
    ap.add_argument("--model", default=None)
    args = ap.parse_args()
    decide: Any = importlib.import_module("mapcheck.changes.decide")  # the module, not the re-exported function
    fit = decide.fit_observed

    def traced(xy: np.ndarray, consistent: list[Any]) -> Any:
        out = fit(xy, consistent)
        rng = np.array([o.range_m for o in consistent])
        perp = np.array([decide.perp_at_centre(o) for o in consistent])
        mid = np.round(xy.mean(axis=0), 1)
        print(f"moved line at {mid.tolist()} (map frame): fitted offset {out[0]:.2f} m, {len(consistent)} detections")
        for lo in range(0, 60, 10):
            m = (rng >= lo) & (rng < lo + 10)
            if m.any():
                print(
                    f"  {lo}-{lo + 10} m: {int(m.sum())} detections, offset median {np.median(perp[m]):.2f} "
                    f"min {perp[m].min():.2f} max {perp[m].max():.2f} m"
                )
        return out

    decide.fit_observed = traced
    logs = [LogInput((p,)) for p in sorted(args.town.glob("drive*.mcap"))]
    with tempfile.TemporaryDirectory() as tmp:
        validate(logs, args.town / "stale" / "map.osm", Path(tmp) / "report", args.model, store=args.town / "store")


if __name__ == "__main__":
    main()
