"""Stop-line network timings on this machine: per-frame inference latency and training step time.

    .venv/bin/python benchmarks/bench_infer.py [--models default,small] [--threads 2] [--runs 30]

Inference goes through ``Predictor`` (BatchNorm folded, channels-last) on one default grid (1 x C x 320 x 256,
C = the fusion channels); "plain" is the unfolded network in NCHW layout, for comparison. Training steps use
the ``train`` code path pieces (joint loss, Adam) at batch 16 on 160 x 128 crops (the default recipe) and on
full grids. Random weights: timings do not depend on them.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from mapcheck.grid.spec import GridSpec
from mapcheck.model.checkpoint import save_checkpoint
from mapcheck.model.infer import Predictor
from mapcheck.model.loss import LossWeights, joint_loss
from mapcheck.model.unet import build_model, count_parameters, model_config

try:
    from mapcheck.grid.fusion import CHANNELS
except ImportError:  # fusion not installed yet: ten generic channels
    CHANNELS = tuple(f"ch{i}" for i in range(10))


def times_ms(fn, runs: int, warmup: int = 3) -> list[float]:  # type: ignore[no-untyped-def]
    """Wall milliseconds of ``runs`` calls of ``fn`` after ``warmup`` untimed ones."""
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(runs):
        t = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t) * 1000)
    return out


def bench_inference(name: str, spec: GridSpec, threads: int, runs: int) -> None:
    torch.manual_seed(0)
    model = build_model(len(CHANNELS), name).eval()
    grid = np.random.default_rng(0).random((1, len(CHANNELS), *spec.shape)).astype(np.float32)
    with tempfile.TemporaryDirectory() as tmp:
        save_checkpoint(Path(tmp) / "m", model, channels=CHANNELS, spec=spec)
        pred = Predictor(Path(tmp) / "m", threads=threads, batch_size=8)
        fast = times_ms(lambda: pred.predict(grid), runs)
        batch = np.repeat(grid, 8, axis=0)
        per_frame_b8 = [t / 8 for t in times_ms(lambda: pred.predict(batch), max(3, runs // 8))]
        plain = Predictor(Path(tmp) / "m", threads=threads, fold_bn=False)
        plain.channels_last = False
        plain.model = plain.model.to(memory_format=torch.contiguous_format)  # type: ignore[call-overload]
        slow = times_ms(lambda: plain.predict(grid), max(5, runs // 3))
        diff = float(np.abs(pred.predict(grid) - plain.predict(grid)).max())
        torch.set_num_threads(1)  # CPU time of one thread: robust to other processes sharing the cores
        c0 = time.process_time()
        for _ in range(5):
            pred.predict(grid)
        cpu1 = (time.process_time() - c0) / 5 * 1000
        torch.set_num_threads(threads)
    med, p90 = statistics.median(fast), float(np.percentile(fast, 90))
    print(
        f"infer  {name:8s} params {count_parameters(model):>9,d}  1x{len(CHANNELS)}x{spec.height}x{spec.width}  "
        f"min {min(fast):6.1f} median {med:6.1f} p90 {p90:6.1f} ms  batch8 {min(per_frame_b8):6.1f} ms/frame (min)  "
        f"plain-NCHW min {min(slow):6.1f} ms  1-thread CPU {cpu1:6.1f} ms  max|dp| {diff:.1e}"
    )


def bench_train_step(name: str, hw: tuple[int, int], threads: int, runs: int, batch: int = 16) -> float:
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = build_model(len(CHANNELS), name).train().to(memory_format=torch.channels_last)  # type: ignore[call-overload]
    opt = torch.optim.Adam(model.parameters(), lr=1e-4, weight_decay=2e-4)
    x = torch.rand(batch, len(CHANNELS), *hw).contiguous(memory_format=torch.channels_last)
    tgt = {
        "mask": (torch.rand(batch, *hw) > 0.99).to(torch.uint8),
        "dist": torch.rand(batch, *hw),
        "dir": torch.rand(batch, 2, *hw),
    }
    w = LossWeights.from_fraction(0.01)

    def step() -> None:
        loss, _ = joint_loss(model(x), tgt, w)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    ts = times_ms(step, runs, warmup=2)
    med = statistics.median(ts) / 1000
    best = min(ts) / 1000
    steps_2h = int(7200 * 0.85 / med)  # 15 % left for data loading and validation
    print(
        f"train  {name:8s} batch {batch} {hw[0]}x{hw[1]}  min {best:5.2f} median {med:5.2f} s/step  "
        f"-> ~{steps_2h} steps = ~{steps_2h * batch:,d} sample-passes in 2 h"
    )
    return med


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--models", default="default,small")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--runs", type=int, default=30)
    ap.add_argument("--no-train", action="store_true")
    args = ap.parse_args()
    spec = GridSpec()
    print(
        f"load average {os.getloadavg()[0]:.2f}; torch {torch.__version__}, {args.threads} threads, "
        f"grid {spec.height}x{spec.width}, "
        f"{len(CHANNELS)} channels; target <= 50 ms/frame"
    )
    for name in args.models.split(","):
        model_config(name)
        bench_inference(name, spec, args.threads, args.runs)
    if not args.no_train:
        for name in args.models.split(","):
            bench_train_step(name, (160, 128), args.threads, 5)
            bench_train_step(name, (spec.height, spec.width), args.threads, 3)


if __name__ == "__main__":
    main()
