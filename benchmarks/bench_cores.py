"""How much two CPU-bound processes gain on this machine over one (the ceiling of any two-process pipeline).

    .venv/bin/python benchmarks/bench_cores.py [--seconds 2]

Runs the same numpy loop alone, then in two processes at once, and prints the wall time of each and the
throughput ratio (2.0 = two independent cores).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import time

import numpy as np


def work(n: int) -> float:
    a = np.random.default_rng(0).random(35_000).astype(np.float32)
    t = time.perf_counter()
    for _ in range(n):
        b = np.sqrt(a * a + np.float32(1.0))
        np.arctan2(a, b)
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=2.0)
    a = ap.parse_args()
    work(200)
    n = max(1, int(200 * a.seconds / work(200)))
    alone = work(n)
    with mp.get_context("fork").Pool(2) as pool:
        pair = pool.map(work, [n, n])
    print(f"alone {alone:.2f} s; two at once {pair[0]:.2f} / {pair[1]:.2f} s; "
          f"throughput x{2 * alone / max(pair):.2f} of one process")


if __name__ == "__main__":
    main()
