"""Per-log work on a Dask cluster: one task per log, evidence into the store, failures as skipped logs.

``--scheduler tcp://HOST:PORT`` uses a running cluster (``dask scheduler`` / ``dask worker``, or any deployment);
without it, ``--workers N`` (N > 1) starts a local cluster of N single-threaded worker processes on 127.0.0.1.
Each worker loads the model once (a per-process cache keyed by checkpoint path and threads); per-log work
reads no map, so none is sent. A task replays its log (a path the workers can read: a shared or mounted folder),
writes its evidence and snapshots to the store (a shared folder or an fsspec URL) atomically and returns the
key. A task
that fails is retried ``retries`` times (a killed worker's task is rescheduled by Dask itself); after that the
log is reported as skipped with the reason. A failed attempt leaves nothing in the store.
"""

from __future__ import annotations

import contextlib
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from mapcheck.config import Config
from mapcheck.errors import MapcheckError, RunError


def log_task(paths: Sequence[str], config_values: dict[str, Any], model_path: str, threads: int, store_url: str,
             key: str) -> dict[str, Any]:
    """One log on a worker: replay, detect, store the evidence; returns the key and the frame count."""
    from mapcheck.validate.inputs import LogInput
    from mapcheck.validate.pool import worker_config, worker_predictor
    from mapcheck.validate.process import process_log
    from mapcheck.validate.resultdoc import result_doc
    from mapcheck.validate.store import EvidenceStore

    with tempfile.TemporaryDirectory(prefix="mapcheck-task-") as tmp:
        log = LogInput.from_specs(paths)
        res = process_log(log, worker_predictor(model_path, threads), worker_config(config_values),
                          Path(tmp) / "snaps")
        snaps = {stamp: png.read_bytes() for stamp, png in res.snapshots.items()}
        EvidenceStore(store_url).write(key, result_doc(res), snaps)
    return {"key": key, "frames": len(res.frames)}


def _reason(exc: BaseException) -> str:
    if isinstance(exc, MapcheckError):
        return exc.message
    name = type(exc).__name__
    return f"{name}: {exc}" if str(exc) else name


def run_tasks(
    todo: Sequence[tuple[str, Sequence[str], str]],
    config: Config,
    model_path: str,
    store_url: str,
    scheduler: str | None = None,
    workers: int = 2,
    retries: int = 2,
    progress: Callable[[str, float], None] | None = None,
) -> dict[str, str]:
    """Run ``(name, paths, key)`` logs as Dask tasks; the reasons of those that failed, by name."""
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError as exc:  # pragma: no cover - a dependency of the package
        raise RunError("dask.distributed is not installed", hint="pip install 'dask[distributed]'") from exc
    values = {k: dict(v) for k, v in config.values.items()}
    threads = 1 if scheduler is None else int(config.get("model", "threads"))
    with contextlib.ExitStack() as stack:
        if scheduler is None:
            cluster = stack.enter_context(LocalCluster(  # type: ignore[no-untyped-call]
                n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                dashboard_address=None, silence_logs=50,
            ))
            client = stack.enter_context(Client(cluster))  # type: ignore[no-untyped-call]
        else:
            try:
                client = stack.enter_context(Client(scheduler, timeout="15s"))  # type: ignore[no-untyped-call]
            except (OSError, TimeoutError) as exc:
                raise RunError(f"cannot reach the Dask scheduler {scheduler}",
                               hint="check --scheduler (tcp://HOST:PORT) and that the scheduler runs") from exc
        futures = {
            client.submit(log_task, list(paths), values, model_path, threads, store_url, key, retries=retries,
                          key=f"mapcheck-log-{key}", pure=False): name
            for name, paths, key in todo
        }
        failed: dict[str, str] = {}
        for fut in as_completed(futures):  # type: ignore[no-untyped-call]
            name = futures[fut]
            try:
                fut.result()
            except Exception as exc:  # noqa: BLE001 - any task failure becomes a skipped log with its reason
                failed[name] = _reason(exc)
            if progress:
                progress(name, 1.0)
    return failed
