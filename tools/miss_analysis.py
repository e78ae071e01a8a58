"""Why lines are missed: dump per-frame predictions of evaluation logs, then classify the misses of a range bin.

    .venv/bin/python tools/miss_analysis.py dump OUT_DIR [--model CKPT] LOG=MAP [LOG=MAP ...]
    .venv/bin/python tools/miss_analysis.py report OUT_DIR --range 40 50 [--list]
    .venv/bin/python tools/miss_analysis.py score OUT_DIR [--model CKPT] --min-length 1.0 1.3 [--hysteresis 0.5 0.7]

``dump`` runs the pipeline as ``mapcheck evaluate`` does (one frame per second) and stores, per log, the
probability map, the intensity and markings channels, the ground-truth and the predicted segments (ego frame).
``report`` associates them with Algorithm 1 (8 degrees, 2 m) and counts, for the ground-truth lines of the bin
that were missed: how many had a prediction within 3 m that failed only on angle (found but fitted rotated),
how many had no probability above 0.5 on their cells (not detected), how many were barely seen by the lidar;
and for the unmatched predictions of the bin: how many lay on a line (within 3 m) but rotated; for dumps of simulated
towns (world.json beside the map), the views and misses per junction arm count (3 = T-junction).
``score`` re-extracts the segments from the stored probabilities with the checkpoint's threshold and each
``--min-length`` (the rest as `validate`'s defaults) and prints F1 per bin: the extraction step, without the
network. ``--average-with DIR2`` scores the mean of two models' probabilities (a two-model ensemble; DIR2 a dump
of the same logs), ``--thresholds T ...`` global thresholds instead of the checkpoint's.
``--hysteresis LOW ...`` also scores hysteresis extraction: components of ``prob >= LOW`` that hold at least 3
cells above the checkpoint's threshold, fitted on all their cells (longer support for the line's
angle). Used for the miss analysis in docs/results.md.
"""

from __future__ import annotations

import argparse
import json
import math
from collections import Counter
from pathlib import Path

import numpy as np

from mapcheck.config import Config
from mapcheck.detect.association import associate
from mapcheck.detect.bins import segment_range_m
from mapcheck.detect.segments import Segment, segments_to_array
from mapcheck.evaluation.logs import EVAL_MAX_DIST_M, gt_segments_ego
from mapcheck.geo import SE2
from mapcheck.grid.spec import GridSpec
from mapcheck.hdmap import load_map
from mapcheck.sim.world import load_world


def dump(out: Path, model: str | None, pairs: list[str]) -> None:
    from mapcheck.model.infer import Predictor
    from mapcheck.validate.inputs import LogInput
    from mapcheck.validate.process import ReplayStats, iter_predictions

    out.mkdir(parents=True, exist_ok=True)
    pred = Predictor(model, threads=2)
    (out / "spec.json").write_text(json.dumps(pred.spec.to_dict()))
    for pair in pairs:
        log, map_path = pair.split("=", 1)
        hd = load_map(map_path)
        probs, gts, segs, chans, poses = [], [], [], [], []
        for g, prob, ss in iter_predictions(LogInput((Path(log),)), pred, Config.default(), ReplayStats()):
            se2 = g.map_T_ego.to_se2()
            poses.append((se2.x_m, se2.y_m, se2.yaw_rad))
            gt = gt_segments_ego(hd, se2, pred.spec)
            probs.append(prob.astype(np.float16))
            gts.append(np.array([s.as_array() for s in gt]).reshape(-1, 2, 2))
            segs.append(np.array([s.as_array() for s in ss]).reshape(-1, 2, 2))
            chans.append(np.stack([g.channel("intensity"), g.channel("markings")]).astype(np.float16))
        name = f"{Path(log).parent.name.replace(':', '_')}_{Path(log).stem}"
        np.savez_compressed(out / f"{name}.npz", prob=np.stack(probs), ch=np.stack(chans),
                            gt=np.array(gts, dtype=object), seg=np.array(segs, dtype=object),
                            pose=np.array(poses), map_path=str(Path(map_path).resolve()))
        print(name, len(probs), "frames", flush=True)


def _angle_deg(a: Segment, b: Segment) -> float:
    return abs((math.degrees(a.orientation_rad) - math.degrees(b.orientation_rad) + 90.0) % 180.0 - 90.0)


def _nearest(s: Segment, others: list[Segment]) -> tuple[float, float] | None:
    """(centre distance m, angle deg) of the segment in ``others`` whose centre is nearest ``s``'s."""
    if not others:
        return None
    d = [float(np.hypot(*(o.midpoint - s.midpoint))) for o in others]
    k = int(np.argmin(d))
    return d[k], _angle_deg(s, others[k])


def _junction_arms(d: dict[str, np.ndarray] | np.lib.npyio.NpzFile) -> tuple[np.ndarray, np.ndarray] | None:
    """Midpoints (map frame) and arm counts of the simulated town's stop lines, from world.json beside the map."""
    if "map_path" not in d:
        return None
    town = Path(str(d["map_path"])).parent
    if not (town / "world.json").is_file():
        return None
    world = load_world(town)
    degree = {i["id"]: i["degree"] for i in world.intersections}
    mids = np.array([s.xy_m.mean(axis=0) for s in world.stop_lines_truth]).reshape(-1, 2)
    return mids, np.array([degree.get(s.intersection_id, 0) for s in world.stop_lines_truth])


def _arms_of(gt: list[Segment], pose: np.ndarray, arms: tuple[np.ndarray, np.ndarray]) -> list[int]:
    """Arm count of the junction of each ego-frame ground-truth line (its nearest world stop line's)."""
    map_T_ego = SE2(float(pose[0]), float(pose[1]), float(pose[2]))
    mids = map_T_ego.apply(np.array([s.midpoint for s in gt]).reshape(-1, 2))
    near = np.argmin(np.linalg.norm(mids[:, None, :] - arms[0][None, :, :], axis=2), axis=1)
    return [int(arms[1][j]) for j in near]


def report(out: Path, lo: float, hi: float, listing: bool) -> None:
    spec = GridSpec.from_dict(json.loads((out / "spec.json").read_text()))
    misses, fps, n_gt, n_tp = [], [], 0, 0
    by_arms: Counter[tuple[int, bool]] = Counter()
    for fn in sorted(out.glob("*.npz")):
        d = np.load(fn, allow_pickle=True)  # our own dump (object arrays of segment coordinates)
        arms = _junction_arms(d)
        for k in range(d["prob"].shape[0]):
            gt = [Segment(a[0], a[1], frame="ego") for a in d["gt"][k]]
            sg = [Segment(a[0], a[1], frame="ego") for a in d["seg"][k]]
            res = associate(gt, sg, 8.0, 0.0, EVAL_MAX_DIST_M) if gt and sg else None
            matched = {m.gt_index for m in res.matches} if res else set()
            prob, ch = d["prob"][k].astype(np.float32), d["ch"][k].astype(np.float32)
            rng = segment_range_m(segments_to_array(gt)) if gt else np.zeros(0)
            gt_arms = _arms_of(gt, d["pose"][k], arms) if arms is not None and gt else [0] * len(gt)
            for i, s in enumerate(gt):
                if not lo <= rng[i] < hi:
                    continue
                n_gt += 1
                by_arms[(gt_arms[i], i in matched)] += 1
                if i in matched:
                    n_tp += 1
                    continue
                cells = spec.rasterize_lines([s.as_array()], 0.3).astype(bool)
                misses.append({
                    "log": fn.stem, "frame": k, "range_m": round(float(rng[i]), 1),
                    "p_max": float(prob[cells].max()) if cells.any() else 0.0,
                    "seen": float(np.mean(ch[0][cells] > 0)) if cells.any() else 0.0,
                    "nearest_pred": _nearest(s, sg),
                })
            prng = segment_range_m(segments_to_array(sg)) if sg else np.zeros(0)
            unmatched = set(res.unmatched_pred) if res else set(range(len(sg)))
            for j in sorted(unmatched):
                if lo <= prng[j] < hi:
                    fps.append({"log": fn.stem, "frame": k, "range_m": round(float(prng[j]), 1),
                                "nearest_gt": _nearest(sg[j], gt)})
    rotated = [m for m in misses if m["nearest_pred"] and m["nearest_pred"][0] < 3.0 and m["nearest_pred"][1] > 8.0]
    print(f"{lo:g}-{hi:g} m: {n_gt} ground-truth views, {n_tp} matched, {len(misses)} missed, "
          f"{len(fps)} unmatched predictions")
    err = float(np.median([m["nearest_pred"][1] for m in rotated])) if rotated else float("nan")
    print(f"missed, found but rotated > 8 deg (a prediction within 3 m): {len(rotated)}; "
          f"angle error median {err:.1f} deg")
    print(f"missed, no probability > 0.5 on the line: {sum(m['p_max'] < 0.5 for m in misses)}; "
          f"lidar saw < 30 % of its cells: {sum(m['seen'] < 0.3 for m in misses)}")
    fp_rot = [f for f in fps if f["nearest_gt"] and f["nearest_gt"][0] < 3.0 and f["nearest_gt"][1] > 8.0]
    print(f"unmatched predictions on a line but rotated > 8 deg: {len(fp_rot)}; nothing within 5 m: "
          f"{sum(1 for f in fps if not f['nearest_gt'] or f['nearest_gt'][0] >= 5.0)}")
    print("misses per log:", dict(Counter(m["log"] for m in misses).most_common()))
    for n_arms in sorted({a for a, _ in by_arms if a}):
        seen = by_arms[(n_arms, True)] + by_arms[(n_arms, False)]
        print(f"lines at {n_arms}-arm junctions: {seen} views, {by_arms[(n_arms, False)]} missed")
    if listing:
        for m in misses:
            print("miss", m)
        for f in fps:
            print("unmatched", f)


def _hysteresis_mask(prob: np.ndarray, thr: float | np.ndarray, low: float) -> np.ndarray:
    import cv2

    n, lab = cv2.connectedComponents((prob >= low).astype(np.uint8), connectivity=8, ltype=cv2.CV_32S)
    strong = np.bincount(lab[prob >= thr], minlength=n) >= 3
    strong[0] = False
    return np.asarray(strong[lab])


def score(
    out: Path,
    model: str | None,
    min_lengths: list[float],
    lows: list[float],
    average_with: Path | None = None,
    thresholds: list[float] | None = None,
) -> None:
    from mapcheck.model.infer import Predictor
    from mapcheck.validate.process import model_threshold

    cfg = Config.default()
    pred = Predictor(model, threads=1)
    spec = GridSpec.from_dict(json.loads((out / "spec.json").read_text()))
    thr = model_threshold(pred, cfg)
    merge = [float(cfg.get("lines", k)) for k in ("merge_dist_m", "merge_angle_deg", "merge_max_gap_m")]
    files = sorted(out.glob("*.npz"))
    data = [dict(np.load(fn, allow_pickle=True)) for fn in files]  # our own dump
    if average_with is not None:  # the mean probability of two models: an ensemble, scored offline
        for d, fn in zip(data, files, strict=True):
            other = np.load(average_with / fn.name, allow_pickle=True)["prob"]
            if other.shape != d["prob"].shape:
                raise SystemExit(f"{fn.name}: {other.shape} frames in {average_with}, {d['prob'].shape} in {out}")
            d["prob"] = ((d["prob"].astype(np.float32) + other.astype(np.float32)) / 2).astype(np.float16)
    runs = [(ml, None) for ml in min_lengths] + [(min_lengths[0], low) for low in lows]
    for t_fixed in thresholds or [None]:
        if t_fixed is not None:
            thr = t_fixed
            print(f"threshold {t_fixed:g}:")
        _score_runs(data, spec, thr, runs, merge)


def _score_runs(
    data: list[dict[str, np.ndarray]],
    spec: GridSpec,
    thr: float | np.ndarray,
    runs: list[tuple[float, float | None]],
    merge: list[float],
) -> None:
    from mapcheck.detect.segments import mask_to_segments
    from mapcheck.evaluation.metrics import RangeBinnedMetrics

    for ml, low in runs:
        m = RangeBinnedMetrics()
        for d in data:
            for k in range(d["prob"].shape[0]):
                gt = [Segment(a[0], a[1], frame="ego") for a in d["gt"][k]]
                prob = d["prob"][k].astype(np.float32)
                if low is None:
                    segs = mask_to_segments(prob, spec, thr, 3, ml, *merge)
                else:
                    segs = mask_to_segments(_hysteresis_mask(prob, thr, low), spec, 0.5, 3, ml, *merge)
                m.add_frame(gt, segs, 8.0, 0.0, EVAL_MAX_DIST_M)
        f1 = [b["f1"] or 0.0 for b in m.to_json()["bins"]]
        label = f"min_length {ml:g} m" + ("" if low is None else f", hysteresis from {low:g}")
        print(f"{label}: F1 {' / '.join(f'{x * 100:.1f}' for x in f1)}; mean {np.mean(f1):.3f}")


def main() -> None:
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="cmd", required=True)
    a = sub.add_parser("dump")
    a.add_argument("out", type=Path)
    a.add_argument("pairs", nargs="+", help="LOG=MAP")
    a.add_argument("--model", default=None)
    b = sub.add_parser("report")
    b.add_argument("out", type=Path)
    b.add_argument("--range", nargs=2, type=float, default=(40.0, 50.0))
    b.add_argument("--list", action="store_true")
    c = sub.add_parser("score")
    c.add_argument("out", type=Path)
    c.add_argument("--model", default=None)
    c.add_argument("--min-length", nargs="+", type=float, default=[1.0])
    c.add_argument("--hysteresis", nargs="*", type=float, default=[])
    c.add_argument("--average-with", type=Path, help="another model's dump of the same logs: score the mean")
    c.add_argument("--thresholds", nargs="+", type=float, help="global thresholds instead of the checkpoint's")
    args = ap.parse_args()
    if args.cmd == "dump":
        dump(args.out, args.model, args.pairs)
    elif args.cmd == "score":
        score(args.out, args.model, args.min_length, args.hysteresis, args.average_with, args.thresholds)
    else:
        report(args.out, args.range[0], args.range[1], args.list)


if __name__ == "__main__":
    main()
