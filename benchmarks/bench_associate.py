"""Time Algorithm 1 on 1000 x 1000 lines and the mask -> segments step on the default 320 x 256 grid.

Run: .venv/bin/python benchmarks/bench_associate.py [--repeat N]
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from collections.abc import Callable

import numpy as np

from mapcheck.detect.association import associate
from mapcheck.detect.segments import extract_segments, mask_to_segments, merge_segments
from mapcheck.grid.spec import GridSpec


def random_lines(rng: np.random.Generator, n: int, extent_m: float) -> np.ndarray:
    c = rng.uniform(-extent_m, extent_m, size=(n, 2))
    a = rng.uniform(0.0, np.pi, size=n)
    half = rng.uniform(1.5, 6.0, size=n)[:, None]
    u = np.column_stack([np.cos(a), np.sin(a)])
    return np.stack([c - half * u, c + half * u], axis=1)


def timeit(fn: Callable[[], object], repeat: int) -> tuple[float, float]:
    fn()  # warm-up
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), min(ts)


def busy_mask(spec: GridSpec, rng: np.random.Generator) -> np.ndarray:
    """A probability map of a busy intersection: 16 stop lines (some broken), blobs of noise."""
    lines = []
    for k in range(16):
        a = math.radians(90.0 * (k % 2) + rng.normal(0.0, 3.0))
        c = np.array([rng.uniform(-15.0, 50.0), rng.uniform(-25.0, 25.0)])
        u = np.array([math.cos(a), math.sin(a)])
        lines.append(np.stack([c - 4.0 * u, c + 4.0 * u]))
    prob = spec.rasterize_lines(lines, width_m=0.45).astype(np.float64) * rng.uniform(0.6, 1.0, spec.shape)
    for _ in range(24):  # cut the lines into fragments with 2-cell gaps
        r, c = rng.integers(0, spec.height - 2), rng.integers(0, spec.width - 2)
        prob[:, c : c + 2] *= rng.random() > 0.5
        prob[r : r + 2, :] *= rng.random() > 0.5
    for r, c in zip(rng.integers(0, spec.height - 3, 60), rng.integers(0, spec.width - 3, 60), strict=True):
        prob[r : r + 3, c : c + 3] = rng.uniform(0.5, 1.0)  # 3x3 noise blobs
    return prob


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args()
    rng = np.random.default_rng(0)

    gt = random_lines(rng, 1000, 500.0)
    pred = gt + rng.normal(0.0, 0.2, size=gt.shape)
    med, best = timeit(lambda: associate(gt, pred), args.repeat)
    r = associate(gt, pred)
    print(f"associate 1000 x 1000 sparse (500 m square): median {med * 1e3:.1f} ms, best {best * 1e3:.1f} ms "
          f"(n_pos {r.n_pos}, n_neg {r.n_neg})")  # fmt: skip

    gt_d = random_lines(rng, 1000, 30.0)  # dense: a 60 m square, most pairs overlap somewhere
    pred_d = np.concatenate([gt_d[:500] + rng.normal(0.0, 0.3, size=(500, 2, 2)), random_lines(rng, 500, 30.0)])
    med, best = timeit(lambda: associate(gt_d, pred_d), args.repeat)
    r = associate(gt_d, pred_d)
    print(f"associate 1000 x 1000 dense (60 m square):   median {med * 1e3:.1f} ms, best {best * 1e3:.1f} ms "
          f"(n_pos {r.n_pos}, n_neg {r.n_neg})")  # fmt: skip

    spec = GridSpec()
    prob = busy_mask(spec, rng)
    med, best = timeit(lambda: extract_segments(prob, spec), args.repeat)
    segs = extract_segments(prob, spec)
    print(f"extract_segments {spec.height}x{spec.width}: median {med * 1e3:.2f} ms, best {best * 1e3:.2f} ms "
          f"({len(segs)} components)")  # fmt: skip
    med, best = timeit(lambda: merge_segments(segs), args.repeat)
    print(f"merge_segments of {len(segs)}: median {med * 1e3:.2f} ms, best {best * 1e3:.2f} ms "
          f"-> {len(merge_segments(segs))} segments")  # fmt: skip
    med, best = timeit(lambda: mask_to_segments(prob, spec), args.repeat)
    out = mask_to_segments(prob, spec)
    print(f"mask_to_segments {spec.height}x{spec.width} (extract+merge+filter): median {med * 1e3:.2f} ms, "
          f"best {best * 1e3:.2f} ms -> {len(out)} lines >= 1 m")  # fmt: skip


if __name__ == "__main__":
    main()
