"""On-disk training samples (numpy only): compressed npz shards plus a JSON manifest, writer and split.

Layout of a dataset folder ``DS``::

    DS/manifest.json          format, channels, grid (GridSpec dict), input_dtype, samples, summary
    DS/shards/shard-00000.npz x_00000 ... (C, H, W) inputs, m_00000 ... (H, W) uint8 masks,
                              map_T_ego (N, 4, 4) float64, stamp_ns (N,) int64

Inputs are stored as ``uint8`` or ``float16``. uint8 quantization is per channel, ``v = (q - zero) * step``:
channels in [0, 1] use zero 0, step 1/255; signed channels (names with ``cos``/``sin``, or ``signed_channels``)
in [-1, 1] use zero 127, step 1/127, so 0 stays exact. Values outside are clipped; the manifest counts them per
channel (``info.clipped_values``) and stores each channel's ``zero`` and ``step`` (``quant``).

Only the mask is stored: distance and direction maps are recomputed on load (``targets.make_targets``), so
target parameters are training settings, not dataset settings. Each manifest
sample records shard, index, log, town, stamp_ns and its foreground fraction. A dataset is written atomically:
an interrupted build leaves no folder behind.
"""

from __future__ import annotations

import contextlib
import json
import shutil
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mapcheck.errors import InputError, InputNotFoundError
from mapcheck.geo import SE3
from mapcheck.grid.spec import GridSpec
from mapcheck.io import atomic_dir
from mapcheck.typing import Float32Array

DATASET_FORMAT = "mapcheck.dataset/1"
MANIFEST = "manifest.json"
INPUT_DTYPES = ("uint8", "float16")


def is_signed(channel: str) -> bool:
    """Channels assumed to range over [-1, 1] (direction cosines/sines); others over [0, 1]."""
    tokens = channel.lower().replace("-", "_").split("_")
    return "cos" in tokens or "sin" in tokens


@dataclass(frozen=True)
class SampleMeta:
    """One sample's place on disk and provenance."""

    shard: str
    index: int
    log: str
    town: str
    stamp_ns: int
    fg_fraction: float


@dataclass(frozen=True)
class Manifest:
    """A dataset's manifest (``DS/manifest.json``)."""

    root: Path
    channels: tuple[str, ...]
    spec: GridSpec
    input_dtype: str
    samples: tuple[SampleMeta, ...]
    info: dict[str, Any] = field(default_factory=dict)
    quant: tuple[tuple[float, float], ...] = ()  # per channel (zero, step) of uint8 inputs

    def dequantize(self, x: np.ndarray, sel: np.ndarray | None = None) -> Float32Array:
        """(C, H, W) stored inputs (channels ``sel`` of the dataset, all by default) -> float32 values."""
        if x.dtype != np.uint8:
            return x.astype(np.float32)
        q = np.asarray(self.quant or [(0.0, 1.0 / 255.0)] * len(self.channels), dtype=np.float32)
        q = q if sel is None else q[sel]
        out: Float32Array = (x.astype(np.float32) - q[:, 0, None, None]) * q[:, 1, None, None]
        return out

    def groups(self, by: str) -> list[str]:
        """Sorted distinct towns (``by='town'``) or logs (``by='log'``)."""
        return sorted({_group(s, by) for s in self.samples})

    def foreground_fraction(self, indices: Sequence[int] | None = None) -> float:
        """Mean foreground pixel fraction over the samples (all by default)."""
        idx = range(len(self.samples)) if indices is None else indices
        vals = [self.samples[i].fg_fraction for i in idx]
        return float(np.mean(vals)) if vals else 0.0

    def summary(self, indices: Sequence[int] | None = None) -> dict[str, Any]:
        """Counts per town and log, for checkpoint metadata."""
        idx = list(range(len(self.samples)) if indices is None else indices)
        towns: dict[str, int] = {}
        logs: dict[str, int] = {}
        for i in idx:
            s = self.samples[i]
            towns[s.town] = towns.get(s.town, 0) + 1
            logs[s.log] = logs.get(s.log, 0) + 1
        return {"samples": len(idx), "towns": towns, "logs": logs, "fg_fraction": self.foreground_fraction(idx)}


def _group(s: SampleMeta, by: str) -> str:
    if by == "town":
        return s.town
    if by == "log":
        return s.log
    raise InputError(f"unknown split key {by!r}", hint="split by 'town' or 'log'")


def open_dataset(root: str | Path) -> Manifest:
    """Read ``root/manifest.json``."""
    r = Path(root)
    path = r / MANIFEST
    if not path.is_file():
        raise InputNotFoundError(
            f"no dataset manifest at {path}", hint="build a dataset with `mapcheck dataset LOG... --map MAP --out DS`"
        )
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        if data.get("format") != DATASET_FORMAT:
            raise ValueError(f"format {data.get('format')!r}, expected {DATASET_FORMAT}")
        samples = tuple(SampleMeta(**s) for s in data["samples"])
        return Manifest(
            r,
            tuple(data["channels"]),
            GridSpec.from_dict(data["grid"]),
            data["input_dtype"],
            samples,
            data.get("info", {}),
            tuple((float(z), float(st)) for z, st in data.get("quant", [])),
        )
    except (ValueError, KeyError, TypeError) as exc:
        raise InputError(f"dataset manifest is invalid ({exc})", where=str(path), hint="rebuild the dataset") from exc


class ShardWriter:
    """Write samples into ``out_dir`` (replaced atomically on ``close``); use as a context manager.

    With ``append`` an existing dataset in ``out_dir`` (same channels and grid) is carried over and extended.
    """

    def __init__(
        self,
        out_dir: str | Path,
        channels: Sequence[str],
        spec: GridSpec,
        *,
        input_dtype: str = "uint8",
        shard_size: int = 64,
        info: dict[str, Any] | None = None,
        append: bool = False,
        signed_channels: Sequence[str] | None = None,
    ) -> None:
        if input_dtype not in INPUT_DTYPES:
            raise InputError(f"unknown input dtype {input_dtype!r}", hint=f"use one of {', '.join(INPUT_DTYPES)}")
        if shard_size < 1:
            raise InputError(f"shard_size must be >= 1, got {shard_size}")
        self.out_dir = Path(out_dir)
        self.channels = tuple(channels)
        self.spec = spec
        self.input_dtype = input_dtype
        self.shard_size = shard_size
        self.info = dict(info or {})
        signed = set(signed_channels) if signed_channels is not None else {c for c in self.channels if is_signed(c)}
        self.quant = tuple((127.0, 1.0 / 127.0) if c in signed else (0.0, 1.0 / 255.0) for c in self.channels)
        self._lo = np.asarray([-1.0 if c in signed else 0.0 for c in self.channels], np.float32)[:, None, None]
        old = open_dataset(self.out_dir) if append and (self.out_dir / MANIFEST).is_file() else None
        if old is not None and (
            old.channels != self.channels
            or old.spec != spec
            or old.input_dtype != input_dtype
            or (input_dtype == "uint8" and old.quant and old.quant != self.quant)
        ):
            raise InputError(
                "cannot append: the existing dataset has other channels, grid or input dtype",
                where=str(self.out_dir),
                hint="write to a new --out folder",
            )
        self._stack = contextlib.ExitStack()
        self._tmp = self._stack.enter_context(atomic_dir(self.out_dir))
        (self._tmp / "shards").mkdir()
        self._samples: list[SampleMeta] = []
        self._shard_no = 0
        self._in_shard = 0
        if old is not None:
            for shard in sorted({s.shard for s in old.samples}):
                shutil.copy2(self.out_dir / "shards" / shard, self._tmp / "shards" / shard)
            self._samples = list(old.samples)
            self._shard_no = len({s.shard for s in old.samples})
            merged = {**old.info, **self.info}
            for key, val in self.info.items():
                if isinstance(val, dict) and isinstance(old.info.get(key), dict):
                    merged[key] = {**old.info[key], **val}
            self.info = merged
        self._buf: dict[str, np.ndarray] = {}
        self._poses: list[np.ndarray] = []
        self._stamps: list[int] = []
        self._clipped = np.zeros(len(self.channels), dtype=np.int64)
        self._nonfinite = 0
        self._closed = False

    def _shard_name(self) -> str:
        return f"shard-{self._shard_no:05d}.npz"

    def add(
        self, grid: Float32Array, mask: np.ndarray, *, log: str, town: str, stamp_ns: int, map_T_ego: SE3 | np.ndarray
    ) -> None:
        """Append one sample: ``grid`` (C, H, W) float, ``mask`` (H, W) {0, 1}."""
        g = np.asarray(grid, dtype=np.float32)
        m = (np.asarray(mask) > 0).astype(np.uint8)
        if g.shape != (len(self.channels), *self.spec.shape) or m.shape != self.spec.shape:
            raise InputError(
                f"sample of shape {g.shape} / mask {m.shape} does not match the dataset",
                hint=f"expected ({len(self.channels)}, {self.spec.height}, {self.spec.width})",
            )
        finite = np.isfinite(g)
        if not finite.all():
            self._nonfinite += int(np.count_nonzero(~finite))
            g = np.where(finite, g, 0.0).astype(np.float32)
        if self.input_dtype == "uint8":
            self._clipped += np.count_nonzero((g < self._lo) | (g > 1.0), axis=(1, 2))
            q = np.asarray(self.quant, dtype=np.float32)
            stored = np.round(np.clip(g, self._lo, 1.0) / q[:, 1, None, None] + q[:, 0, None, None]).astype(np.uint8)
        else:
            stored = g.astype(np.float16)
        pose = map_T_ego.matrix if isinstance(map_T_ego, SE3) else np.asarray(map_T_ego, dtype=np.float64)
        if pose.shape != (4, 4):
            raise InputError(f"map_T_ego must be an SE3 or a 4x4 matrix, got shape {pose.shape}")
        k = self._in_shard
        shard = self._shard_name()
        self._buf[f"x_{k:05d}"] = stored
        self._buf[f"m_{k:05d}"] = m
        self._poses.append(pose)
        self._stamps.append(int(stamp_ns))
        self._samples.append(SampleMeta(shard, k, str(log), str(town), int(stamp_ns), float(m.mean())))
        self._in_shard += 1
        if self._in_shard == self.shard_size:
            self._flush()

    def _flush(self) -> None:
        if not self._buf:
            return
        shard = self._samples[-1].shard
        arrays: dict[str, Any] = {
            "map_T_ego": np.stack(self._poses),
            "stamp_ns": np.asarray(self._stamps, dtype=np.int64),
            **self._buf,
        }
        np.savez_compressed(self._tmp / "shards" / shard, **arrays)
        self._buf, self._poses, self._stamps = {}, [], []
        self._shard_no += 1
        self._in_shard = 0

    def __len__(self) -> int:
        return len(self._samples)

    def close(self) -> Manifest:
        """Flush, write the manifest and move the folder into place."""
        if self._closed:
            raise InputError("ShardWriter already closed")
        self._flush()
        clipped = {c: int(n) for c, n in zip(self.channels, self._clipped, strict=True) if n}
        info = {**self.info, "clipped_values": clipped, "nonfinite_values": self._nonfinite}
        doc = {
            "format": DATASET_FORMAT,
            "channels": list(self.channels),
            "grid": self.spec.to_dict(),
            "input_dtype": self.input_dtype,
            "quant": [list(q) for q in self.quant],
            "info": info,
            "samples": [asdict(s) for s in self._samples],
        }
        (self._tmp / MANIFEST).write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
        self._closed = True
        self._stack.close()
        return open_dataset(self.out_dir)

    def abort(self) -> None:
        """Discard everything written so far."""
        if not self._closed:
            self._closed = True
            self._stack.__exit__(RuntimeError, RuntimeError("aborted"), None)

    def __enter__(self) -> ShardWriter:
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if exc_type is None:
            if not self._closed:
                self.close()
        else:
            self.abort()


def split_samples(
    manifest: Manifest, by: str = "town", *, val: Sequence[str] | None = None, val_fraction: float = 0.2, seed: int = 0
) -> tuple[list[int], list[int]]:
    """(train, validation) sample indices with no town (or log) in both.

    ``val`` names the validation groups; otherwise whole groups are drawn (seeded) until they hold at least
    ``val_fraction`` of the samples, leaving at least one group for training.
    """
    names = manifest.groups(by)
    if val is not None:
        unknown = sorted(set(val) - set(names))
        if unknown:
            raise InputError(f"validation {by}s {unknown} are not in the dataset", hint=f"it has {names}")
        chosen = set(val)
    else:
        if len(names) < 2:
            raise InputError(
                f"cannot split by {by}: the dataset has only {names}",
                hint="add samples from another town/log, split by the other key, or train without validation",
            )
        order = list(np.random.default_rng(seed).permutation(len(names)))
        counts = {n: 0 for n in names}
        for s in manifest.samples:
            counts[_group(s, by)] += 1
        chosen = set()
        total = len(manifest.samples)
        for i in order[:-1]:
            chosen.add(names[i])
            if sum(counts[n] for n in chosen) >= val_fraction * total:
                break
    train = [i for i, s in enumerate(manifest.samples) if _group(s, by) not in chosen]
    val_idx = [i for i, s in enumerate(manifest.samples) if _group(s, by) in chosen]
    return train, val_idx
