"""``validate``: many logs against one map -> a change report. Library entry point behind the CLI."""

from __future__ import annotations

import datetime as dt
import json
import math
import multiprocessing as mp
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mapcheck.changes import DecisionParams, DetectionRates, EvidenceAccumulator, Finding, decide
from mapcheck.config import Config
from mapcheck.grid.spec import GridSpec, grid_spec_for
from mapcheck.hdmap import HDMap, load_map
from mapcheck.io import write_text_atomic
from mapcheck.model.api import StopLinePredictor
from mapcheck.report import ReportInputs, write_report
from mapcheck.validate.cache import cache_key, load_cached, save_cached, staging_dir
from mapcheck.validate.digest import checkpoint_sha256, file_sha256
from mapcheck.validate.inputs import LogInput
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


def _init_worker(model_path: str, threads: int) -> None:
    from mapcheck.model.infer import Predictor

    _WORKER["predictor"] = Predictor(model_path, threads=threads, batch_size=INFER_BATCH)


def _work(log: LogInput, config_values: dict[str, Any], snapshot_dir: Path) -> LogResult:
    # The workers already fill the cores: no replay process of their own (same results, logs.prefetch).
    values = {**config_values, "logs": {**config_values["logs"], "prefetch": False}}
    return process_log(log, _WORKER["predictor"], Config(values), snapshot_dir)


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
) -> ValidateResult:
    """Replay, detect, associate and decide over ``logs``; write the report to ``out_dir`` atomically."""
    from mapcheck.model.checkpoint import checkpoint_paths, default_checkpoint
    from mapcheck.model.infer import Predictor

    cfg = config or Config.default()
    t_start = time.perf_counter()
    hd = hdmap or load_map(map_path, cfg)
    map_sha = file_sha256(Path(map_path))
    model_path = default_checkpoint(model)
    threads = int(cfg.get("model", "threads"))
    predictor = Predictor(model_path, threads=threads, batch_size=INFER_BATCH)
    grid_spec_for(cfg, predictor.spec)  # a config [grid] the checkpoint does not share is an error
    model_sha = checkpoint_sha256(*checkpoint_paths(predictor.checkpoint.path))
    cache = Path(cache_dir) if cache_dir is not None else Path(out_dir or default_out_dir()).parent / ".mapcheck-cache"
    keys = {lg: cache_key(lg.sha256(), map_sha, model_sha, cfg.digest()) for lg in logs}
    results: dict[LogInput, LogResult] = {}
    todo = []
    for lg in logs:
        hit = load_cached(cache, keys[lg])
        if hit is not None:
            results[lg] = hit
            if progress:
                progress(lg.name, 1.0)
        else:
            todo.append(lg)
    results.update(_process(todo, predictor, model_path, cfg, workers, cache, keys, progress))
    ordered = [results[lg] for lg in logs]
    t0 = time.perf_counter()
    rates = _rates(predictor.checkpoint.meta)
    findings = run_decisions(hd, predictor.spec, ordered, cfg, rates)
    t_decide = time.perf_counter() - t0
    decisive = _decisive_snapshots(findings, ordered)
    stages: dict[str, float] = {}
    for r in ordered:
        for name, v in r.stages_s.items():
            stages[name] = stages.get(name, 0.0) + v
    stages["decide"] = t_decide
    rtf = realtime_factor(ordered)
    info = ReportInputs(
        inputs=_inputs(logs, results, map_path, map_sha),
        model={
            "name": predictor.checkpoint.path.name,
            "sha256": model_sha,
            "rates": {
                "recall": list(rates.recall),
                "precision": list(rates.precision),
                "source": rates.source,
            },
        },
        config_hash=cfg.digest(),
        snapshots=decisive,
        extra=None,
    )
    out = Path(out_dir) if out_dir is not None else default_out_dir()
    summary = write_report(out, findings, hd.frame, info)
    perf = {
        "stages_s": {k: round(v, 3) for k, v in stages.items()},
        "realtime_factor": None if math.isnan(rtf) else round(rtf, 2),
        "wall_s": round(time.perf_counter() - t_start, 3),
    }
    write_text_atomic(out / "timing.json", json.dumps(perf, indent=1) + "\n")
    return ValidateResult(out, findings, summary, ordered, hd)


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
        with ProcessPoolExecutor(min(workers, len(todo)), ctx, _init_worker, (str(model_path), per)) as pool:
            values = {k: dict(v) for k, v in cfg.values.items()}
            futs = {lg: pool.submit(_work, lg, values, staging_dir(cache, keys[lg])) for lg in todo}
            for lg in todo:
                results[lg] = save_cached(cache, keys[lg], futs[lg].result())
                if progress:
                    progress(lg.name, 1.0)
    else:
        for lg in todo:
            cb = (lambda f, name=lg.name: progress(name, f)) if progress else None
            res = process_log(lg, predictor, cfg, staging_dir(cache, keys[lg]), cb)
            results[lg] = save_cached(cache, keys[lg], res)
    return results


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
    logs: Sequence[LogInput], results: dict[LogInput, LogResult], map_path: str | Path, map_sha: str
) -> dict[str, Any]:
    """The report's ``inputs``: the map and, per log, its files, digest, frames, duration and issues."""
    return {
        "map": {"path": str(map_path), "sha256": map_sha},
        "logs": [
            {
                "path": [str(p) for p in lg.paths],
                "name": lg.name,
                "sha256": results[lg].sha256,
                "frames": len(results[lg].frames),
                "duration_s": round(results[lg].log_duration_s, 3),
                "cached": results[lg].cached,
                "issues": results[lg].issues[:50],
            }
            for lg in logs
        ],
    }
