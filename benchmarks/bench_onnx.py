"""ONNX Runtime against torch for the stop-line network on CPU: per-frame latency at equal output.

The model issue asks for ONNX Runtime only if it measurably speeds CPU inference at equal output; this
benchmark is how that was decided (docs/performance.md). onnxruntime is not a project dependency:

    .venv/bin/pip install onnxruntime onnx onnxscript
    .venv/bin/python benchmarks/bench_onnx.py [--threads 2] [--runs 40] [--rounds 3] [--batch 1 4] [--log LOG]

The torch side is ``Predictor`` on the packaged default checkpoint (BatchNorm folded, channels-last,
``inference_mode``). The ONNX side exports the same folded network, segmentation head and foreground probability
included, with the ``torch.onnx`` dynamo exporter (batch dimension dynamic) and runs it in ONNX Runtime with all
graph optimizations and the same thread count, twice: with its worker threads allowed to busy-wait between runs
(ONNX Runtime's default) and without (what a process that fuses grids on the same two cores needs). Printed: max
|dp| against torch on random grids (and on a fused grid of ``--log``); the CPU time per frame on one thread
(robust to machine load and CPU steal); then per round and batch size min / median wall ms per frame, the three
alternating so that they see the same load.
"""

from __future__ import annotations

import argparse
import copy
import logging
import os
import statistics
import sys
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from bench_infer import times_ms  # benchmarks/ is on sys.path when this script runs

from mapcheck.model.infer import Predictor
from mapcheck.model.loss import foreground_probability


class _SegProbability(torch.nn.Module):
    """The network's segmentation head as probabilities: the graph ``Predictor.predict`` computes."""

    def __init__(self, net: torch.nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return foreground_probability(self.net(x, heads=("seg",))["seg"])


def export_onnx(pred: Predictor) -> bytes:
    """The folded network of ``pred`` as a serialized ONNX graph for (B, C, H, W) float32 input."""
    net = _SegProbability(copy.deepcopy(pred.model).to(memory_format=torch.contiguous_format)).eval()  # type: ignore[call-overload]
    x = torch.zeros(2, len(pred.channels), pred.spec.height, pred.spec.width)
    batch = torch.export.Dim("batch", min=2, max=64)  # min 2 keeps the dimension symbolic; batch 1 runs too
    logging.getLogger("torch.onnx").setLevel(logging.ERROR)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        prog = torch.onnx.export(
            net, (x,), dynamo=True, dynamic_shapes={"x": {0: batch}}, input_names=["grid"], output_names=["prob"],
            verbose=False, optimize=True,
        )
    assert prog is not None
    data: bytes = prog.model_proto.SerializeToString()
    return data


def ort_session(blob: bytes, threads: int, spinning: bool) -> Callable[[np.ndarray], np.ndarray]:
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.add_session_config_entry("session.intra_op.allow_spinning", "1" if spinning else "0")
    sess: Any = ort.InferenceSession(blob, so, providers=["CPUExecutionProvider"])

    def run(g: np.ndarray) -> np.ndarray:
        return np.asarray(sess.run(None, {"grid": g})[0]).reshape(g.shape[0], g.shape[2], g.shape[3])

    return run


def _cpu_ms(fn: Callable[[], object], runs: int = 5) -> float:
    fn()
    c0 = time.process_time()
    for _ in range(runs):
        fn()
    return (time.process_time() - c0) / runs * 1000


def _log_grid(pred: Predictor, log: Path) -> np.ndarray:
    """The fused grid of a drive log after its first 200 lidar sweeps, in the checkpoint's channels."""
    from mapcheck.grid.fusion import CHANNELS, fuse_log
    from mapcheck.logs.replay import LogReplay

    frame = next(fuse_log(LogReplay([log]), every_n=200, spec=pred.spec))
    return pred.check(frame.grid, channels=CHANNELS)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--runs", type=int, default=40)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--batch", type=int, nargs="+", default=[1, 4])
    ap.add_argument("--log", type=Path, help="a drive log: also compare the outputs on one of its fused grids")
    args = ap.parse_args()
    try:
        import onnxruntime
    except ImportError:
        sys.exit("bench_onnx: onnxruntime is not installed; .venv/bin/pip install onnxruntime onnx onnxscript")
    pred = Predictor(None, threads=args.threads, batch_size=max(args.batch))
    t0 = time.perf_counter()
    blob = export_onnx(pred)
    export_s = time.perf_counter() - t0
    c, h, w = len(pred.channels), pred.spec.height, pred.spec.width
    print(
        f"load average {os.getloadavg()[0]:.2f}; torch {torch.__version__}, onnxruntime {onnxruntime.__version__}, "
        f"{args.threads} threads, grid 1x{c}x{h}x{w}; export {export_s:.1f} s"
    )
    runners: dict[str, Callable[[np.ndarray], np.ndarray]] = {
        "torch": pred.predict,
        "ort-spin": ort_session(blob, args.threads, True),
        "ort-nospin": ort_session(blob, args.threads, False),
    }
    rng = np.random.default_rng(0)
    grids = {b: rng.random((b, c, h, w), dtype=np.float32) for b in args.batch}
    for b, g in grids.items():
        dp = np.abs(pred.predict(g) - runners["ort-nospin"](g)).max()
        print(f"batch {b}: max|dp| against torch on random grids {dp:.1e}")
    if args.log is not None:
        real = _log_grid(pred, args.log)
        dp = np.abs(pred.predict(real) - runners["ort-nospin"](real)).max()
        print(f"max|dp| on a fused grid of {args.log.name}: {dp:.1e}")

    one_t = Predictor(None, threads=1)
    one_o = ort_session(blob, 1, False)
    g1 = grids[min(grids)][:1]
    cpu = {"torch": [], "onnxruntime": []}  # type: dict[str, list[float]]
    for _ in range(3):
        cpu["torch"].append(_cpu_ms(lambda: one_t.predict(g1)))
        cpu["onnxruntime"].append(_cpu_ms(lambda: one_o(g1)))
    torch.set_num_threads(args.threads)
    print(
        "1 thread, batch 1, CPU time per frame (min of 3 x 5): "
        + ", ".join(f"{k} {min(v):.1f} ms" for k, v in cpu.items())
    )
    for r in range(1, args.rounds + 1):
        for b, g in grids.items():
            n = max(5, args.runs // b)
            cells = []
            for name, fn in runners.items():
                ts = [t / b for t in times_ms(lambda fn=fn, g=g: fn(g), n)]
                cells.append(f"{name} {min(ts):5.1f} / {statistics.median(ts):5.1f}")
            print(f"round {r} batch {b} (min / median ms per frame): " + "  ".join(cells), flush=True)


if __name__ == "__main__":
    main()
