"""Fusion cost of frames received from the replay process against the same frames prepared in-process.

    .venv/bin/python benchmarks/bench_prefetch_frames.py --log LOG [--frames 200] [--raw-dtypes]

Collects the first N frames of LOG twice: through ``frames(prefetch=True, prepare=...)``, slowly enough that
the child prepares them all, and in-process, then prepared locally. Times ``Fuser.update`` over each list,
twice, interleaved. With ``--raw-dtypes`` the arrays from the child keep their unpickled dtype objects (what the
replay process did before it canonicalized them), which shows what numpy's ``ufunc.at`` costs on them. LOG is any
drive log, e.g. a town of ``tools/train_default.sh WORK sim``: ``WORK/towns/grid:13/drive1.mcap``. Figures are
printed, not asserted.
"""

from __future__ import annotations

import argparse
import pickle
import time

import cv2

from mapcheck.config import Config
from mapcheck.grid.fusion import Fuser
from mapcheck.logs import prefetch
from mapcheck.logs.replay import open_log
from mapcheck.logs.types import SensorFrame

cv2.setNumThreads(1)


def per_frame_ms(frames: list[SensorFrame]) -> float:
    f = Fuser()
    t = time.perf_counter()
    for x in frames:
        f.update(x)
    return (time.perf_counter() - t) / len(frames) * 1e3


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--log", required=True, help="a drive log, e.g. WORK/towns/grid:13/drive1.mcap")
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--raw-dtypes", action="store_true", help="skip the dtype canonicalization")
    a = ap.parse_args()
    if a.raw_dtypes:
        prefetch._Unpickler.find_class = pickle.Unpickler.find_class  # type: ignore[method-assign]
    f0 = Fuser()
    child = []
    with open_log(a.log, Config.default()) as rep:
        for x in rep.frames(prefetch=True, prepare=f0.prepare_frame):
            child.append(x)
            time.sleep(0.01)  # a slow consumer: the ring stays full, so the child prepares every frame
            if len(child) == a.frames:
                break
    with open_log(a.log, Config.default()) as rep:
        local = [f0.prepare_frame(x) for _, x in zip(range(a.frames), rep.frames(prefetch=False), strict=False)]
    n = sum("lidar" in x.prepared for x in child)
    print(f"{len(child)} frames, {n} prepared in the child")
    for _ in range(2):
        print(f"from the replay process {per_frame_ms(child):.2f} ms/frame; prepared in-process "
              f"{per_frame_ms(local):.2f} ms/frame")


if __name__ == "__main__":
    main()
