"""Logs processed in this process (``--workers 1``), and the staging rules every path shares.

Each log's snapshots are written to a staging folder while it is processed; a failed or interrupted log's
folder is removed, and ``sweep_stale`` removes those a killed run left behind. ``--workers N`` (N > 1) and
``--scheduler`` run the logs as Dask tasks instead (validate/cluster.py).
"""

from __future__ import annotations

import shutil
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Protocol

from mapcheck.config import Config
from mapcheck.model.api import StopLinePredictor
from mapcheck.validate.inputs import LogInput
from mapcheck.validate.process import LogResult, process_log

INFER_BATCH = 4  # fastest per frame on the 2-core CPU (measured: 1 -> 29.8 ms, 4 -> 22.0 ms, 8 -> 29.6 ms)


class ResultSink(Protocol):
    """Where per-log results go: a staging folder per key while a log is processed, then the stored result."""

    def staging(self, key: str) -> Path:
        """The folder a log's snapshots are written to while it is processed."""
        ...

    def save(self, key: str, res: LogResult) -> LogResult:
        """Store a finished result (its snapshots move out of staging); returns it as stored."""
        ...

    def discard(self, keys: Iterable[str]) -> None:
        """Remove the staging folders of ``keys`` (a failed or interrupted attempt)."""
        ...


def sweep_stale(cache: Path, before: float) -> None:
    """Remove the staging and temp folders a killed run left in ``cache``: those with nothing newer than ``before``."""
    if not cache.is_dir():
        return
    for d in [*cache.glob(".*.staging"), *cache.glob(".*.tmp")]:
        try:
            newest = max([d.stat().st_mtime, *(q.stat().st_mtime for q in d.rglob("*"))])
        except OSError:
            continue
        if d.is_dir() and newest < before:
            shutil.rmtree(d, ignore_errors=True)


def process_serial(
    todo: Sequence[LogInput],
    predictor: StopLinePredictor,
    cfg: Config,
    sink: ResultSink,
    keys: dict[LogInput, str],
    progress: Callable[[str, float], None] | None,
) -> dict[LogInput, LogResult]:
    """Process the logs one after the other in this process, storing each result."""
    results: dict[LogInput, LogResult] = {}
    for lg in todo:
        cb = (lambda f, name=lg.name: progress(name, f)) if progress else None
        try:
            res = process_log(lg, predictor, cfg, sink.staging(keys[lg]), cb)
        except BaseException:
            sink.discard([keys[lg]])
            raise
        results[lg] = sink.save(keys[lg], res)
    return results
