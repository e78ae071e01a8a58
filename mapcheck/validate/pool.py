"""Local parallel processing: a spawn-context process pool whose workers load the model once and die with the parent.

Workers ignore SIGINT (the parent's) and end when the parent is gone, even by SIGKILL (PR_SET_PDEATHSIG on Linux
and a getppid poll). On an interrupt or a failed log the parent cancels what is left, terminates the workers and
discards this run's staging folders, so nothing a failed attempt wrote is used.
"""

from __future__ import annotations

import contextlib
import ctypes
import multiprocessing as mp
import os
import shutil
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from pathlib import Path
from typing import Any, Protocol

from mapcheck.config import Config
from mapcheck.model.api import StopLinePredictor
from mapcheck.validate.inputs import LogInput
from mapcheck.validate.process import LogResult, process_log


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


_WORKER: dict[tuple[str, int], StopLinePredictor] = {}  # (checkpoint path, threads) -> predictor
INFER_BATCH = 4  # fastest per frame on the 2-core CPU (measured: 1 -> 29.8 ms, 4 -> 22.0 ms, 8 -> 29.6 ms)
_PR_SET_PDEATHSIG = 1  # linux/prctl.h
PARENT_POLL_S = 0.5


def _exit_with_parent(parent_pid: int) -> None:
    """End this worker once ``parent_pid`` is gone, even by SIGKILL: PR_SET_PDEATHSIG on Linux, a getppid poll."""
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        except (OSError, AttributeError):
            pass

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    if os.getppid() != parent_pid:  # the parent died before the death signal was asked for
        os._exit(1)
    threading.Thread(target=watch, name="mapcheck-parent-watch", daemon=True).start()


def _init_worker(model_path: str, threads: int, parent_pid: int) -> None:
    # Ctrl-C reaches the whole process group: the parent stops the workers itself, and they die with it.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _exit_with_parent(parent_pid)
    worker_predictor(model_path, threads)


def worker_predictor(model_path: str, threads: int) -> StopLinePredictor:
    """A worker process's predictor for ``model_path``: loaded on first use, kept for the worker's life."""
    key = (model_path, threads)
    if key not in _WORKER:
        from mapcheck.model.infer import Predictor

        _WORKER[key] = Predictor(model_path, threads=threads, batch_size=INFER_BATCH)
    return _WORKER[key]


def worker_config(config_values: dict[str, Any]) -> Config:
    """The run's config in a worker, without a replay process of its own.

    The workers already fill the cores; the frames are the same either way (logs.prefetch).
    """
    return Config({**config_values, "logs": {**config_values["logs"], "prefetch": False}})


def _work(log: LogInput, config_values: dict[str, Any], snapshot_dir: Path, model_path: str,
          threads: int) -> LogResult:
    return process_log(log, worker_predictor(model_path, threads), worker_config(config_values), snapshot_dir)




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


def process_logs(
    todo: Sequence[LogInput],
    predictor: StopLinePredictor,
    model_path: Path,
    cfg: Config,
    workers: int,
    sink: ResultSink,
    keys: dict[LogInput, str],
    progress: Callable[[str, float], None] | None,
) -> dict[LogInput, LogResult]:
    """Process the logs not yet stored (in ``workers`` processes when more than one), storing each result."""
    results: dict[LogInput, LogResult] = {}
    if workers > 1 and len(todo) > 1:
        ctx = mp.get_context("spawn")
        per = max(1, int(cfg.get("model", "threads")) // workers)
        initargs = (str(model_path), per, os.getpid())
        pool = ProcessPoolExecutor(min(workers, len(todo)), ctx, _init_worker, initargs)
        futs: dict[LogInput, Future[LogResult]] = {}
        try:
            values = {k: dict(v) for k, v in cfg.values.items()}
            with _sigint_ignored():  # the workers start (on submit) ignoring Ctrl-C, which is the parent's
                for lg in todo:
                    futs[lg] = pool.submit(_work, lg, values, sink.staging(keys[lg]), str(model_path), per)
            for lg in todo:
                results[lg] = sink.save(keys[lg], futs[lg].result())
                if progress:
                    progress(lg.name, 1.0)
        except BaseException:  # interrupted (SIGINT/SIGTERM) or a log failed: stop now, leave no staging behind
            _stop_pool(pool, futs.values())
            sink.discard([keys[lg] for lg in todo])
            raise
        pool.shutdown()
    else:
        for lg in todo:
            cb = (lambda f, name=lg.name: progress(name, f)) if progress else None
            try:
                res = process_log(lg, predictor, cfg, sink.staging(keys[lg]), cb)
            except BaseException:
                sink.discard([keys[lg]])
                raise
            results[lg] = sink.save(keys[lg], res)
    return results


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    """SIGINT ignored in the block (main thread only): processes started there inherit that through exec."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def _stop_pool(pool: ProcessPoolExecutor, futs: Iterable[Future[LogResult]]) -> None:
    """Cancel the logs not started and end the worker processes now, without waiting for the running ones."""
    for f in futs:
        f.cancel()
    procs = list((pool._processes or {}).values())  # no public way to reach them before Python 3.14
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        p.terminate()
    for p in procs:
        p.join(5.0)
        if p.is_alive():
            p.kill()
            p.join(1.0)
