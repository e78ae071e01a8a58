"""Read the "new" findings of a bench_changes work folder against the simulated truth.

    .venv/bin/python tools/new_findings.py build/bench_changes3 [--model CKPT]

Re-decides each town from its per-log cache (run `benchmarks/bench_changes.py` first) and prints, per new
finding: whether it is a true new line (a line the stale map deleted), its views and detections, its distance
to the nearest stop line of the true world, and the nearest known map line of the stale map (finding, distance
of the cluster's midpoint to it, angle between them): what docs/results.md says of the false new lines.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from shapely.geometry import LineString

from mapcheck.changes.evidence import signed_angle_deg
from mapcheck.changes.geometry import point_segment_m
from mapcheck.hdmap import load_map
from mapcheck.validate.inputs import LogInput
from mapcheck.validate.run import validate


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("work", type=Path)
    ap.add_argument("--model", default=None)
    args = ap.parse_args()
    n_false = 0
    for d in sorted(args.work.glob("*_*")):
        if not (d / "truth.json").is_file():
            continue
        truth = json.loads((d / "truth.json").read_text())
        deleted = [np.array(c["true"]["xy_m"]) for c in truth["changes"] if c["change"] == "deleted"]
        world = load_map(d / "world" / "map.osm")
        logs = [LogInput((p,)) for p in sorted(d.glob("drive*.mcap"))]
        res = validate(logs, d / "stale" / "map.osm", d / "report", args.model, store=d / "store")
        known = [f for f in res.findings if f.finding in ("confirmed", "moved") and f.map_xy_m is not None]
        for f in res.findings:
            if f.finding != "new" or f.observed_xy_m is None:
                continue
            xy = f.observed_xy_m
            true_new = any(float(np.linalg.norm(t.mean(axis=0) - xy.mean(axis=0))) < 3.0 for t in deleted)
            n_false += not true_new
            ls = LineString(xy)
            d_world = min(LineString(s.xy_m).distance(ls) for s in world.stop_lines.values())
            line = ""
            if known:
                geoms = [(k, g) for k in known for g in (k.map_xy_m, k.observed_xy_m) if g is not None]
                k, g = min(geoms, key=lambda kg: point_segment_m(xy[[0, -1]].mean(axis=0), kg[1][[0, -1]]))
                line = (f"nearest known line {k.stop_line_id} ({k.finding}): midpoint "
                        f"{point_segment_m(xy[[0, -1]].mean(axis=0), g[[0, -1]]):.1f} m from it, angle "
                        f"{signed_angle_deg(g[[0, -1]], xy[[0, -1]]):.0f} deg")
            print(f"{d.name} {'true ' if true_new else 'FALSE'} new: {f.observations} views, {f.detections} "
                  f"detections, {d_world:.1f} m from a world stop line; {line}")
    print(f"false new lines: {n_false}")


if __name__ == "__main__":
    main()
