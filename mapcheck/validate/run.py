"""``validate``: many logs against one map -> a change report. Library entry point behind the CLI."""

from __future__ import annotations

import contextlib
import ctypes
import datetime as dt
import json
import math
import multiprocessing as mp
import os
import shutil
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mapcheck.changes import DecisionParams, DetectionRates, EvidenceAccumulator, Finding, decide
from mapcheck.config import Config
from mapcheck.errors import InputError
from mapcheck.grid.spec import GridSpec, grid_spec_for
from mapcheck.hdmap import HDMap, load_map
from mapcheck.io import write_text_atomic
from mapcheck.model.api import StopLinePredictor
from mapcheck.report import ReportInputs, write_report
from mapcheck.validate.cache import cache_key, load_cached, save_cached, staging_dir
from mapcheck.validate.digest import checkpoint_sha256, file_sha256
from mapcheck.validate.inputs import LogInput
from mapcheck.validate.overlap import LogScreen
from mapcheck.validate.process import LogResult, process_log


@dataclass(frozen=True)
class ValidateResult:
    """What a validate run produced."""

    out_dir: Path
    findings: list[Finding]
    summary: dict[str, Any]
    results: list[LogResult]
    hdmap: HDMap


def decision_params(config: Config) -> DecisionParams:
    """DecisionParams from the [validate] section."""
    return DecisionParams(moved_threshold_m=float(config.get("validate", "moved_threshold_m")))


def accumulate(hdmap: HDMap, spec: GridSpec, results: Sequence[LogResult], config: Config) -> EvidenceAccumulator:
    """Evidence over all logs' frames, in log order then time order (deterministic)."""
    acc = EvidenceAccumulator(
        hdmap,
        spec,
        max_range_m=float(config.get("validate", "max_range_m")),
        search_margin_m=float(config.get("associate", "search_margin_m")),
    )
    for res in sorted(results, key=lambda r: (r.log, r.sha256)):
        acc.add_frames(res.frames)
        acc.add_ego_trace(res.log, res.ego_trace)
    return acc


def run_decisions(
    hdmap: HDMap, spec: GridSpec, results: Sequence[LogResult], config: Config, rates: DetectionRates
) -> list[Finding]:
    """Accumulate and decide."""
    return decide(accumulate(hdmap, spec, results, config), rates, decision_params(config))


def realtime_factor(results: Sequence[LogResult]) -> float:
    """Log seconds per wall second over the processed (not cached) logs; nan when none was processed."""
    done = [r for r in results if not r.cached]
    wall = sum(r.stages_s.get("total", 0.0) for r in done)
    return sum(r.log_duration_s for r in done) / wall if wall > 0 else math.nan


def default_out_dir() -> Path:
    """reports/<UTC date>/."""
    return Path("reports") / dt.datetime.now(dt.UTC).strftime("%Y-%m-%d")


def _rates(meta: dict[str, Any]) -> DetectionRates:
    rb = (meta.get("metrics") or {}).get("range_bins")
    if isinstance(rb, list):
        return DetectionRates.from_metrics({"bins": rb})
    if isinstance(rb, dict):
        return DetectionRates.from_metrics(rb)
    return DetectionRates()


_WORKER: dict[str, Any] = {}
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
    from mapcheck.model.infer import Predictor

    _WORKER["predictor"] = Predictor(model_path, threads=threads, batch_size=INFER_BATCH)


def _work(log: LogInput, config_values: dict[str, Any], snapshot_dir: Path) -> LogResult:
    # The workers already fill the cores: no replay process of their own (same results, logs.prefetch).
    values = {**config_values, "logs": {**config_values["logs"], "prefetch": False}}
    return process_log(log, _WORKER["predictor"], Config(values), snapshot_dir)


def check_run_args(out: Path, cache: Path, workers: int = 1, fixed_map_of: str | Path | None = None) -> None:
    """InputError (naming the path) for an unwritable ``out``/``cache``, ``workers`` < 1 or a non-OSM fixed map."""
    if fixed_map_of is not None:
        from mapcheck.report.fixed_map import check_fixed_map_source

        check_fixed_map_source(fixed_map_of)
    if workers < 1:
        raise InputError(f"--workers must be >= 1, not {workers}", hint="pass --workers 1 or more")
    if out.exists() and not out.is_dir():
        raise InputError("the report folder is a file", where=str(out), hint="pass --out a folder")
    checks = ((out, out.parent, "the report folder", "--out"), (cache, cache, "the cache", "--cache"))
    for folder, probe, what, flag in checks:
        try:
            probe.mkdir(parents=True, exist_ok=True)
            os.rmdir(tempfile.mkdtemp(prefix=".mapcheck-probe.", dir=probe))
        except OSError as exc:
            raise InputError(
                f"cannot write {what} ({exc.strerror or exc})", where=str(folder), hint=f"pass {flag} a writable folder"
            ) from exc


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


def validate(
    logs: Sequence[LogInput],
    map_path: str | Path,
    out_dir: str | Path | None = None,
    model: str | Path | None = None,
    config: Config | None = None,
    workers: int = 1,
    cache_dir: str | Path | None = None,
    progress: Callable[[str, float], None] | None = None,
    hdmap: HDMap | None = None,
    fixed_map: bool = False,
) -> ValidateResult:
    """Replay, detect, associate and decide over ``logs``; write the report to ``out_dir`` atomically.

    The report folder holds summary.json, changes.geojson, intersections/, report.html, timing.json (run facts:
    stage times, which logs came from the cache) and, with ``fixed_map``, fixed_map.osm; all of it is swapped in
    at once. Unwritable ``out_dir``/``cache_dir`` or ``workers`` < 1 raise InputError before any log is processed.
    """
    from mapcheck.model.checkpoint import checkpoint_paths, default_checkpoint
    from mapcheck.model.infer import Predictor

    cfg = config or Config.default()
    t_start, run_started = time.perf_counter(), time.time()
    out = Path(out_dir) if out_dir is not None else default_out_dir()
    cache = Path(cache_dir) if cache_dir is not None else out.parent / ".mapcheck-cache"
    check_run_args(out, cache, workers, map_path if fixed_map else None)
    hd = hdmap or load_map(map_path, cfg)
    map_sha = file_sha256(Path(map_path))
    model_path = default_checkpoint(model)
    threads = int(cfg.get("model", "threads"))
    predictor = Predictor(model_path, threads=threads, batch_size=INFER_BATCH)
    grid_spec_for(cfg, predictor.spec)  # a config [grid] the checkpoint does not share is an error
    model_sha = checkpoint_sha256(*checkpoint_paths(predictor.checkpoint.path))
    sweep_stale(cache, run_started)
    keys = {lg: cache_key(lg.sha256(), map_sha, model_sha, cfg.digest()) for lg in logs}
    results: dict[LogInput, LogResult] = {}
    todo = []
    screen = LogScreen(hd, str(map_path), cfg)  # the per-log skip policy (validate/overlap.py)
    for lg in logs:
        far = screen.precheck(lg)  # its GNSS fixes put the drive far from the map: not processed
        if far is not None:
            results[lg] = far
            continue
        hit = load_cached(cache, keys[lg])
        if hit is not None:
            results[lg] = hit
            if progress:
                progress(lg.name, 1.0)
        else:
            todo.append(lg)
    results.update(_process(todo, predictor, model_path, cfg, workers, cache, keys, progress))
    ordered = [results[lg] for lg in logs]
    kept = screen.apply(logs, results)  # unreadable, off the map, no frame: skipped; none usable: InputError
    t0 = time.perf_counter()
    rates = _rates(predictor.checkpoint.meta)
    findings = run_decisions(hd, predictor.spec, kept, cfg, rates)
    t_decide = time.perf_counter() - t0
    info = ReportInputs(
        inputs=_inputs(logs, results, map_path, map_sha, screen),
        model=_model_doc(predictor.checkpoint.path.name, model_sha, rates),
        config_hash=cfg.digest(),
        snapshots=_decisive_snapshots(findings, kept),
        extra=None,
    )

    def more(tmp: Path) -> None:  # into the staging folder, before it is swapped in
        write_text_atomic(tmp / "timing.json", json.dumps(_timing(logs, ordered, t_decide, t_start), indent=1) + "\n")
        if fixed_map:
            _write_fixed_map(map_path, findings, tmp / "fixed_map.osm", hd)

    summary = write_report(out, findings, hd.frame, info, more)
    return ValidateResult(out, findings, summary, ordered, hd)


def _write_fixed_map(map_path: str | Path, findings: Sequence[Finding], path: Path, hd: HDMap) -> None:
    from mapcheck.report import fixed_map

    fixed_map.write_fixed_map(map_path, findings, path, hd)


def _model_doc(name: str, sha256: str, rates: DetectionRates) -> dict[str, Any]:
    """The report's ``model``: checkpoint name, digest and the detection rates the decisions used."""
    return {
        "name": name,
        "sha256": sha256,
        "rates": {"recall": list(rates.recall), "precision": list(rates.precision), "source": rates.source},
    }


def _timing(logs: Sequence[LogInput], ordered: Sequence[LogResult], t_decide: float, t_start: float) -> dict[str, Any]:
    """timing.json: the run's facts (stage seconds, realtime factor, wall time, per log whether it was cached)."""
    stages: dict[str, float] = {}
    for r in ordered:
        for name, v in r.stages_s.items():
            stages[name] = stages.get(name, 0.0) + v
    stages["decide"] = t_decide
    rtf = realtime_factor(ordered)
    return {
        "stages_s": {k: round(v, 3) for k, v in stages.items()},
        "realtime_factor": None if math.isnan(rtf) else round(rtf, 2),
        "wall_s": round(time.perf_counter() - t_start, 3),
        "logs": [{"name": lg.name, "cached": r.cached} for lg, r in zip(logs, ordered, strict=True)],
    }


def _process(
    todo: Sequence[LogInput],
    predictor: StopLinePredictor,
    model_path: Path,
    cfg: Config,
    workers: int,
    cache: Path,
    keys: dict[LogInput, str],
    progress: Callable[[str, float], None] | None,
) -> dict[LogInput, LogResult]:
    """Process the logs not in the cache (in ``workers`` processes when more than one), caching each result."""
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
                    futs[lg] = pool.submit(_work, lg, values, staging_dir(cache, keys[lg]))
            for lg in todo:
                results[lg] = save_cached(cache, keys[lg], futs[lg].result())
                if progress:
                    progress(lg.name, 1.0)
        except BaseException:  # interrupted (SIGINT/SIGTERM) or a log failed: stop now, leave no staging behind
            _stop_pool(pool, futs.values())
            _remove_staging(cache, [keys[lg] for lg in todo])
            raise
        pool.shutdown()
    else:
        for lg in todo:
            cb = (lambda f, name=lg.name: progress(name, f)) if progress else None
            try:
                res = process_log(lg, predictor, cfg, staging_dir(cache, keys[lg]), cb)
            except BaseException:
                _remove_staging(cache, [keys[lg]])
                raise
            results[lg] = save_cached(cache, keys[lg], res)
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


def _remove_staging(cache: Path, keys: Iterable[str]) -> None:
    for key in keys:
        shutil.rmtree(staging_dir(cache, key), ignore_errors=True)


def _decisive_snapshots(findings: Sequence[Finding], results: Sequence[LogResult]) -> dict[str, bytes]:
    """The PNG of the first decisive frame of each moved, missing or new finding, by finding key."""
    decisive: dict[str, bytes] = {}
    snaps = {(r.log, s): png for r in results for s, png in r.snapshots.items()}
    for k, f in enumerate(findings):
        key = str(f.stop_line_id) if f.stop_line_id is not None else f"new-{k}"
        for frame in f.decisive_frames[:1]:
            if f.finding in ("moved", "missing", "new") and frame in snaps:
                decisive[key] = snaps[frame].read_bytes()
    return decisive


def _inputs(
    logs: Sequence[LogInput],
    results: dict[LogInput, LogResult],
    map_path: str | Path,
    map_sha: str,
    screen: LogScreen,
) -> dict[str, Any]:
    """The report's ``inputs``: the map and, per log, its files, digest, frames, duration and issues.

    The issues are structured; ``overlap`` is how the drive lies against the map, ``skipped`` why it was not used.
    """
    return {
        "map": {"path": str(map_path), "sha256": map_sha},
        "logs": [
            {
                "path": [str(p) for p in lg.paths],
                "name": lg.name,
                "sha256": results[lg].sha256,
                "frames": len(results[lg].frames),
                "duration_s": round(results[lg].log_duration_s, 3),
                **screen.log_fields(lg, results[lg]),
            }
            for lg in logs
        ],
    }
