"""Fuse a log and save its grids, or compare two such saves channel by channel (did a change move the grids?).

    .venv/bin/python tools/grid_diff.py save LOG OUT.npy [--every-n 50]
    .venv/bin/python tools/grid_diff.py compare A.npy B.npy

``save`` runs ``fuse_log`` (the replay in a second process, as every command does) and stores one grid after
every n-th frame; run it before and after a change to the fusion, then ``compare`` prints, per channel, the
largest absolute difference and the share of cells that differ by more than 1e-4.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from mapcheck.config import Config
from mapcheck.grid.fusion import CHANNELS, fuse_log
from mapcheck.logs.replay import open_log


def main() -> None:
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("save")
    s.add_argument("log")
    s.add_argument("out", type=Path)
    s.add_argument("--every-n", type=int, default=50)
    c = sub.add_parser("compare")
    c.add_argument("a", type=Path)
    c.add_argument("b", type=Path)
    args = ap.parse_args()
    if args.cmd == "save":
        with open_log(args.log, Config.default()) as rep:
            grids = [g.grid for g in fuse_log(rep, every_n=args.every_n)]
        np.save(args.out, np.stack(grids))
        print(f"{len(grids)} grids -> {args.out}")
        return
    a, b = np.load(args.a), np.load(args.b)
    if a.shape != b.shape:
        raise SystemExit(f"shapes differ: {a.shape} vs {b.shape}")
    for i, name in enumerate(CHANNELS):
        d = np.abs(a[:, i].astype(np.float64) - b[:, i])
        print(f"{name:20s} max |diff| {d.max():.3g}, cells > 1e-4: {100 * (d > 1e-4).mean():.4f} %")


if __name__ == "__main__":
    main()
