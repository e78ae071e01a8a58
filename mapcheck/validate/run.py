"""``validate``: many logs against one map -> a change report. Library entry point behind the CLI."""

from __future__ import annotations

import datetime as dt
import json
import math
import os
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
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
from mapcheck.report.channels import channel_presence
from mapcheck.report.coverage import coverage_collection
from mapcheck.report.gpkg import GpkgExtras
from mapcheck.report.history import night_of, previous_report
from mapcheck.report.review import Reviews, gather_reviews, not_rejected, reviewed_history
from mapcheck.validate.digest import checkpoint_sha256, file_sha256
from mapcheck.validate.evidence import StoreSink
from mapcheck.validate.inputs import LogInput
from mapcheck.validate.local import INFER_BATCH, process_serial, sweep_stale
from mapcheck.validate.overlap import LogScreen
from mapcheck.validate.process import LogResult
from mapcheck.validate.store import EvidenceStore, store_key
from mapcheck.validate.window import WindowEvidence, earlier_evidence


@dataclass(frozen=True)
class ValidateResult:
    """What a validate run produced."""

    out_dir: Path
    findings: list[Finding]
    summary: dict[str, Any]
    results: list[LogResult]
    hdmap: HDMap
    processed: list[str] = field(default_factory=list)  # the logs processed in this run (not from the store)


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


def window_decisions(
    hdmap: HDMap, spec: GridSpec, tonight: Sequence[LogResult], earlier: Sequence[LogResult], config: Config,
    rates: DetectionRates,
) -> tuple[list[Finding], list[str]]:
    """(findings, nights): tonight's logs as one night, earlier logs by their night, newer evidence winning."""
    from mapcheck.changes.window import decide_over_nights
    from mapcheck.validate.window import by_night

    tonight_night = night_of(f.stamp_ns for r in tonight for f in r.frames)
    groups = by_night(earlier)
    groups[tonight_night] = [*groups.get(tonight_night, []), *tonight]
    nights = [(n, accumulate(hdmap, spec, rs, config)) for n, rs in sorted(groups.items())]
    return decide_over_nights(nights, rates, decision_params(config)), [n for n, _ in nights]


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


def check_run_args(out: Path, cache: Path, workers: int = 1, fixed_map_of: str | Path | None = None) -> None:
    """InputError (naming the path) for an unwritable ``out``/``cache``, ``workers`` < 1 or a non-OSM fixed map."""
    if fixed_map_of is not None:
        from mapcheck.report.fixed_map import check_fixed_map_source

        check_fixed_map_source(fixed_map_of)
    if workers < 1:
        raise InputError(f"--workers must be >= 1, not {workers}", hint="pass --workers 1 or more")
    if out.exists() and not out.is_dir():
        raise InputError("the report folder is a file", where=str(out), hint="pass --out a folder")
    checks = ((out, out.parent, "the report folder", "--out"), (cache, cache, "the evidence store", "--store"))
    for folder, probe, what, flag in checks:
        try:
            probe.mkdir(parents=True, exist_ok=True)
            os.rmdir(tempfile.mkdtemp(prefix=".mapcheck-probe.", dir=probe))
        except OSError as exc:
            raise InputError(
                f"cannot write {what} ({exc.strerror or exc})", where=str(folder), hint=f"pass {flag} a writable folder"
            ) from exc


def validate(
    logs: Sequence[LogInput],
    map_path: str | Path,
    out_dir: str | Path | None = None,
    model: str | Path | None = None,
    config: Config | None = None,
    workers: int = 1,
    store: str | Path | None = None,
    progress: Callable[[str, float], None] | None = None,
    hdmap: HDMap | None = None,
    fixed_map: bool = False,
    scheduler: str | None = None,
    retries: int = 2,
    review: str | Path | None = None,
    window_s: float = 0.0,
) -> ValidateResult:
    """Replay, detect, associate and decide over ``logs``; write the report to ``out_dir`` atomically.

    Per-log evidence goes to the evidence ``store`` (default ``<out>/../store``), keyed by log, model and config:
    a log already there is not processed again. With ``scheduler`` the logs are Dask tasks on that cluster
    (retried ``retries`` times, then skipped with the reason); else with ``workers`` > 1 on a local Dask cluster of
    that many processes, and with one worker in this process. The report folder
    holds summary.json, changes.geojson, intersections/, report.html, timing.json (run facts: stage times, which
    logs came from the store) and, with ``fixed_map``, fixed_map.osm; all of it is swapped in at once. Unwritable
    ``out_dir``/``store`` or ``workers`` < 1 raise InputError before any log is processed, and so does a bad
    review file: ``review`` (``--review``) or the review.json of the previous report (report/review.py), whose
    decisions the report shows and ``fixed_map`` honours (rejected findings are left out). With ``window_s`` > 0
    the earlier reports' logs (same reports folder) within that much log time join the decision, night by night, newer
    evidence winning (validate/window.py, changes/window.py).
    """
    from mapcheck.model.checkpoint import checkpoint_paths, default_checkpoint
    from mapcheck.model.infer import Predictor

    cfg = config or Config.default()
    t_start, run_started = time.perf_counter(), time.time()
    out = Path(out_dir) if out_dir is not None else default_out_dir()
    st = EvidenceStore(store if store is not None else out.parent / "store")
    check_run_args(out, Path(st.root) if st.local else out.parent, workers, map_path if fixed_map else None)
    reviews = gather_reviews(out, previous_report(out), review)
    hd = hdmap or load_map(map_path, cfg)
    map_sha = file_sha256(Path(map_path))
    model_path = default_checkpoint(model)
    predictor = Predictor(model_path, threads=int(cfg.get("model", "threads")), batch_size=INFER_BATCH)
    grid_spec_for(cfg, predictor.spec)  # a config [grid] the checkpoint does not share is an error
    model_sha = checkpoint_sha256(*checkpoint_paths(predictor.checkpoint.path))
    sink = StoreSink(st)
    sweep_stale(sink.staging_root, run_started)
    keys = {lg: store_key(lg.sha256(), model_sha, cfg.evidence_digest()) for lg in logs}
    results: dict[LogInput, LogResult] = {}
    todo = []
    screen = LogScreen(hd, str(map_path), cfg)  # the per-log skip policy (validate/overlap.py)
    for lg in logs:
        far = screen.precheck(lg)  # its GNSS fixes put the drive far from the map: not processed
        hit = far if far is not None else sink.load(keys[lg])
        if hit is not None:
            results[lg] = hit
            if progress:
                progress(lg.name, 1.0)
        else:
            todo.append(lg)
    try:
        if scheduler is not None or (workers > 1 and len(todo) > 1):
            results.update(_on_cluster(todo, keys, sink, cfg, model_path, (scheduler, workers), retries, progress))
        else:
            results.update(process_serial(todo, predictor, cfg, sink, keys, progress))
        earlier = earlier_evidence(sink, out, hd, list(results.values()), set(keys.values()), model_sha,
                                   cfg.evidence_digest(), window_s)
        return _decide_and_report(logs, results, screen, hd, (map_path, map_sha), predictor, model_sha, cfg, out,
                                  fixed_map, todo, t_start, reviews, earlier)
    finally:
        sink.close()


def _decide_and_report(
    logs: Sequence[LogInput],
    results: dict[LogInput, LogResult],
    screen: LogScreen,
    hd: HDMap,
    map_id: tuple[str | Path, str],
    predictor: StopLinePredictor,
    model_sha: str,
    cfg: Config,
    out: Path,
    fixed_map: bool,
    todo: Sequence[LogInput],
    t_start: float,
    reviews: Reviews | None = None,
    earlier: WindowEvidence | None = None,
) -> ValidateResult:
    """Screen the logs, decide over the kept ones (and the window's ``earlier`` logs) and write the report folder."""
    map_path, map_sha = map_id
    ordered = [results[lg] for lg in logs]
    kept = screen.apply(logs, results)  # unreadable, off the map, no frame: skipped; none usable: InputError
    t0 = time.perf_counter()
    rates = _rates(predictor.checkpoint.meta)
    earlier = earlier or WindowEvidence(0.0)
    if earlier.window_s > 0:
        findings, nights = window_decisions(hd, predictor.spec, kept, earlier.earlier, cfg, rates)
    else:
        findings, nights = run_decisions(hd, predictor.spec, kept, cfg, rates), []
    t_decide = time.perf_counter() - t0
    reviews = reviews or Reviews()
    keys, extra = reviewed_history(findings, previous_report(out), night_of(f.stamp_ns for r in kept for f in r.frames),
                                   reviews)
    if earlier.window_s > 0:
        extra["window"] = earlier.summary(nights)
    info = ReportInputs(
        inputs=_inputs(logs, results, map_path, map_sha, screen, predictor.checkpoint.meta),
        model=_model_doc(predictor.checkpoint.path.name, model_sha, rates),
        config_hash=cfg.digest(),
        snapshots=_decisive_snapshots(findings, [*kept, *earlier.earlier],
                                      int(max(float(cfg.get("validate", "snapshot_every_s")), 1.0) * 1e9)),
        extra=extra,
        gpkg=GpkgExtras(
            [(r.log, f.stamp_ns, d.as_array()) for r in kept for f in r.frames for d in f.detections],
            {r.log: r.ego_trace[:, 1:3] for r in kept},
        ),
        finding_ids=tuple(keys),
        reviews=reviews,
        hdmap=hd,
    )

    coverage = coverage_collection(findings, hd, hd.frame, rates, decision_params(cfg),
                                   float(cfg.get("validate", "inference_hz")))

    def more(tmp: Path) -> None:  # into the staging folder, before it is swapped in
        write_text_atomic(tmp / "timing.json", json.dumps(_timing(logs, ordered, t_decide, t_start), indent=1) + "\n")
        write_text_atomic(tmp / "coverage.geojson", json.dumps(coverage, indent=1) + "\n")
        if fixed_map:
            _write_fixed_map(map_path, not_rejected(findings, keys, reviews), tmp / "fixed_map.osm", hd)

    summary = write_report(out, findings, hd.frame, info, more)
    return ValidateResult(out, findings, summary, ordered, hd, [lg.name for lg in todo])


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


def _decisive_snapshots(findings: Sequence[Finding], results: Sequence[LogResult],
                        within_ns: int = 10**10) -> dict[str, bytes]:
    """The PNG nearest the first decisive frame (same log, within ``within_ns``) of each change, by finding key."""
    decisive: dict[str, bytes] = {}
    snaps: dict[str, list[tuple[int, Path]]] = {}
    for r in results:
        snaps.setdefault(r.log, []).extend(r.snapshots.items())
    for k, f in enumerate(findings):
        key = str(f.stop_line_id) if f.stop_line_id is not None else f"new-{k}"
        for log, stamp in f.decisive_frames[:1]:
            near = [(abs(s - stamp), s, png) for s, png in snaps.get(log, []) if abs(s - stamp) <= within_ns]
            if f.finding in ("moved", "missing", "new") and near:
                decisive[key] = min(near)[2].read_bytes()
    return decisive


def _inputs(
    logs: Sequence[LogInput],
    results: dict[LogInput, LogResult],
    map_path: str | Path,
    map_sha: str,
    screen: LogScreen,
    meta: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The report's ``inputs``: the map and, per log, its files, digest, frames, duration, channels and issues.

    The issues are structured; ``overlap`` is how the drive lies against the map, ``skipped`` why it was not used;
    ``channels`` which inputs it supplied (report/channels.py; the lines quote the checkpoint ``meta``'s rates).
    """
    return {
        "map": {"path": str(map_path), "sha256": map_sha},
        "logs": [
            {
                "path": lg.specs(),  # local paths as given, URLs in their canonical form
                "name": lg.name,
                "sha256": results[lg].sha256,
                "frames": len(results[lg].frames),
                "duration_s": round(results[lg].log_duration_s, 3),
                "channels": channel_presence(results[lg].channels, meta),
                **screen.log_fields(lg, results[lg]),
            }
            for lg in logs
        ],
    }


def _on_cluster(
    todo: Sequence[LogInput],
    keys: dict[LogInput, str],
    sink: StoreSink,
    cfg: Config,
    model_path: Path,
    where: tuple[str | None, int],
    retries: int,
    progress: Callable[[str, float], None] | None,
) -> dict[LogInput, LogResult]:
    """The logs as Dask tasks on ``where``'s scheduler, or on a local cluster of ``where``'s worker count.

    A log whose task failed gets a result that skips it; an interrupted run leaves no staging folder.
    """
    from mapcheck.validate.cluster import run_tasks
    from mapcheck.validate.process import make_issue

    if not todo:
        return {}
    jobs = [(lg.name, lg.specs(), keys[lg]) for lg in todo]
    scheduler, workers = where
    local = sink.store.local
    try:
        failed = run_tasks(jobs, cfg, str(model_path), sink.store.url, scheduler, workers, retries, progress,
                           staging=lambda key: str(sink.staging(key)) if local else None)
    except BaseException:
        sink.discard(keys[lg] for lg in todo)
        raise
    out: dict[LogInput, LogResult] = {}
    for lg in todo:
        res = None if lg.name in failed else sink.load(keys[lg])
        if res is None:
            reason = failed.get(lg.name, "its task wrote no evidence")
            res = LogResult(lg.name, lg.sha256(), [], issues=[make_issue("log_unreadable", reason)])
        out[lg] = replace(res, cached=False)
    return out
