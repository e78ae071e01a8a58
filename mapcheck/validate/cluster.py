"""Per-log work on a Dask cluster: one task per log, evidence into the store, failures as skipped logs.

``--scheduler tcp://HOST:PORT`` uses a running cluster (``dask scheduler`` / ``dask worker``, or any deployment);
without it, ``--workers N`` (N > 1) starts a local cluster of N single-threaded worker processes on 127.0.0.1,
which ignore Ctrl-C (the parent's) and end with the parent, even by SIGKILL (PR_SET_PDEATHSIG on Linux and a
getppid poll). Each worker loads the model once (a per-process cache keyed by checkpoint path and threads);
per-log work reads no map, so none is sent. A task replays its log (a path or URL the workers can read), writes
its evidence and snapshots to the store (a shared folder or an fsspec URL) atomically and returns the key; while
it runs, its snapshots are staged in ``<store>/.<key>.staging`` (a local store) or a temporary folder. A task
that fails is retried ``retries`` times (a killed worker's task is rescheduled by Dask itself); after that the
log is reported as skipped with the reason. A failed attempt leaves nothing in the store. An interrupted run
(SIGINT, SIGTERM) kills the local workers at once and removes their staging folders.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import os
import shutil
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from distributed.diagnostics.plugin import WorkerPlugin

from mapcheck.config import Config
from mapcheck.errors import MapcheckError, RunError
from mapcheck.model.api import StopLinePredictor

_WORKER: dict[tuple[str, int], StopLinePredictor] = {}  # (checkpoint path, threads) -> predictor
_PR_SET_PDEATHSIG = 1  # linux/prctl.h
PARENT_POLL_S = 0.5


def exit_with_parent(parent_pid: int) -> None:
    """End this process once ``parent_pid`` is gone, even by SIGKILL: PR_SET_PDEATHSIG on Linux, a getppid poll."""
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


class ParentWatch(WorkerPlugin):
    """A Dask worker plugin for the local cluster's workers: ignore SIGINT, die with the parent process."""

    name = "mapcheck-parent-watch"

    def __init__(self, parent_pid: int) -> None:
        self.parent_pid = parent_pid

    def setup(self, worker: Any) -> None:
        """Runs in each worker process as it joins."""
        with contextlib.suppress(ValueError):  # not the main thread: Ctrl-C goes to the parent's group anyway
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        exit_with_parent(self.parent_pid)

    def teardown(self, worker: Any) -> None:
        """Nothing to undo."""


def worker_predictor(model_path: str, threads: int) -> StopLinePredictor:
    """A worker process's predictor for ``model_path``: loaded on first use, kept for the worker's life."""
    from mapcheck.validate.local import INFER_BATCH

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


def log_task(specs: Sequence[str], config_values: dict[str, Any], model_path: str, threads: int, store_url: str,
             key: str, staging: str | None = None) -> dict[str, Any]:
    """One log on a worker: replay, detect, store the evidence; returns the key and the frame count.

    ``staging`` is the folder its snapshots go to meanwhile (removed afterwards); None: a temporary folder.
    """
    from mapcheck.validate.inputs import LogInput
    from mapcheck.validate.process import process_log
    from mapcheck.validate.resultdoc import result_doc
    from mapcheck.validate.store import EvidenceStore

    with contextlib.ExitStack() as stack:
        if staging is None:
            folder = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="mapcheck-task-")))
        else:
            folder = Path(staging)
            shutil.rmtree(folder, ignore_errors=True)  # a killed attempt's leftovers
            stack.callback(shutil.rmtree, folder, ignore_errors=True)
        res = process_log(LogInput.from_specs(specs), worker_predictor(model_path, threads),
                          worker_config(config_values), folder / "snaps")
        snaps = {stamp: png.read_bytes() for stamp, png in res.snapshots.items()}
        EvidenceStore(store_url).write(key, result_doc(res), snaps)
    return {"key": key, "frames": len(res.frames)}


def _reason(exc: BaseException) -> str:
    if isinstance(exc, MapcheckError):
        return exc.message
    name = type(exc).__name__
    return f"{name}: {exc}" if str(exc) else name


@contextlib.contextmanager
def _client(scheduler: str | None, workers: int) -> Iterator[Any]:
    """A client of ``scheduler``, or of a local cluster of ``workers`` processes stopped at once on an interrupt."""
    from distributed import Client

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout="15s")  # type: ignore[no-untyped-call]
        except (OSError, TimeoutError) as exc:
            raise RunError(f"cannot reach the Dask scheduler {scheduler}",
                           hint="check --scheduler (tcp://HOST:PORT) and that the scheduler runs") from exc
        with client:
            yield client
        return
    cluster = local_cluster(workers)
    try:
        with Client(cluster) as client:  # type: ignore[no-untyped-call]
            client.register_plugin(ParentWatch(os.getpid()))
            pids = client.run(os.getpid)
            try:
                yield client
            except BaseException:
                # The run ends here: the torn-down cluster's comms may still log "closed" tracebacks after
                # cluster.close (which ends silence_logs); the error line stays the only output.
                logging.getLogger("distributed").setLevel(logging.CRITICAL + 1)
                _kill_local(cluster, pids.values())
                raise
    finally:
        cluster.close(timeout=10)


def local_cluster(workers: int) -> Any:  # noqa: ANN401 - distributed.LocalCluster (untyped)
    """A LocalCluster of ``workers`` one-thread processes on 127.0.0.1, started with ``worker_environ()``."""
    import dask
    from distributed import LocalCluster

    with dask.config.set({"distributed.nanny.pre-spawn-environ": worker_environ()}):
        return LocalCluster(  # type: ignore[no-untyped-call]
            n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None,
            silence_logs=50,
        )


def worker_environ() -> dict[str, Any]:
    """The environment the nannies give their worker processes: Dask's, without ``MALLOC_TRIM_THRESHOLD_``.

    Dask sets it to 64 KiB, which makes glibc return memory after every large free; the per-log work allocates
    and frees big arrays per sweep and ran 1.9x slower so (one 30 s log on one core: 8.2 s against 4.4 s,
    docs/performance.md).
    """
    import dask

    env = dict(dask.config.get("distributed.nanny.pre-spawn-environ", {}) or {})
    env.pop("MALLOC_TRIM_THRESHOLD_", None)
    return env


def _kill_local(cluster: Any, pids: Any) -> None:
    """End the local workers now: no restart by their nannies, SIGKILL to each process."""
    for nanny in list(cluster.workers.values()):
        with contextlib.suppress(AttributeError):
            nanny.close_gracefully()
    for pid in pids:
        with contextlib.suppress(OSError):
            os.kill(int(pid), signal.SIGKILL)


def run_tasks(
    todo: Sequence[tuple[str, Sequence[str], str]],
    config: Config,
    model_path: str,
    store_url: str,
    scheduler: str | None = None,
    workers: int = 2,
    retries: int = 2,
    progress: Callable[[str, float], None] | None = None,
    staging: Callable[[str], str | None] = lambda key: None,
) -> dict[str, str]:
    """Run ``(name, specs, key)`` logs as Dask tasks; the reasons of those that failed, by name.

    ``staging(key)`` names the folder a task stages its snapshots in (None: a temporary folder on the worker).
    """
    from distributed import as_completed

    values = {k: dict(v) for k, v in config.values.items()}
    threads = 1 if scheduler is None else int(config.get("model", "threads"))
    failed: dict[str, str] = {}
    with _client(scheduler, min(workers, len(todo))) as client:
        futures = {
            client.submit(log_task, list(specs), values, model_path, threads, store_url, key, staging(key),
                          retries=retries, key=f"mapcheck-log-{key}", pure=False): name
            for name, specs, key in todo
        }
        for fut in as_completed(futures):  # type: ignore[no-untyped-call]
            name = futures[fut]
            try:
                fut.result()
            except Exception as exc:  # noqa: BLE001 - any task failure becomes a skipped log with its reason
                failed[name] = _reason(exc)
            if progress:
                progress(name, 1.0)
    return failed
