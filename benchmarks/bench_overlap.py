"""validate's per-log processing with and without the network on a second thread, runs interleaved.

    .venv/bin/python benchmarks/bench_overlap.py LOG [--repeat 2]

Runs ``process_log`` (replay, fusion, inference at 1 Hz, lines, snapshots) on LOG with
``validate.overlap_inference`` off and on, alternating, so both see the same machine window; prints the
real-time factor and the stages of each run, then the medians. Figures are printed, not asserted.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from mapcheck.config import Config
from mapcheck.model.infer import Predictor
from mapcheck.validate.inputs import LogInput
from mapcheck.validate.process import process_log
from mapcheck.validate.run import INFER_BATCH


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("log", type=Path)
    ap.add_argument("--repeat", type=int, default=2)
    a = ap.parse_args()
    log = LogInput((a.log,))
    pred = Predictor(None, threads=2, batch_size=INFER_BATCH)
    factors: dict[bool, list[float]] = {False: [], True: []}
    for _ in range(a.repeat):
        for overlap in (False, True):
            cfg = Config.default().merged({"validate": {"overlap_inference": overlap}})
            with tempfile.TemporaryDirectory() as d:
                t0 = time.perf_counter()
                res = process_log(log, pred, cfg, Path(d))
                wall = time.perf_counter() - t0
            factors[overlap].append(res.log_duration_s / wall)
            stages = {k: round(v, 1) for k, v in res.stages_s.items()}
            print(f"overlap_inference={overlap}: {res.log_duration_s / wall:.1f}x real time, stages (s) {stages}",
                  flush=True)
    for overlap, xs in factors.items():
        print(f"{'network on a second thread' if overlap else 'serial'}: median {statistics.median(xs):.1f}x "
              f"over {len(xs)} runs")


if __name__ == "__main__":
    main()
