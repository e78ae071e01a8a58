"""Write a whole report folder atomically: a failed or interrupted run leaves the previous report intact."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mapcheck.changes.findings import Finding
from mapcheck.geo import MapFrame
from mapcheck.hdmap import HDMap
from mapcheck.io import atomic_dir
from mapcheck.report.drawing import DrawingContext
from mapcheck.report.geojson import changes_feature_collection, intersection_feature_collections
from mapcheck.report.gpkg import GpkgExtras, write_gpkg
from mapcheck.report.history import finding_keys
from mapcheck.report.html import PageReview, render_html
from mapcheck.report.review import REVIEW_FILE, Reviews, report_id
from mapcheck.report.summary import summary_document


@dataclass(frozen=True)
class ReportInputs:
    """What the report says about its inputs (paths with hashes), model and config."""

    inputs: dict[str, Any]
    model: dict[str, Any]
    config_hash: str
    stages_s: dict[str, float] | None = None
    snapshots: dict[str, bytes] = field(default_factory=dict)
    extra: dict[str, Any] | None = None
    gpkg: GpkgExtras | None = None  # with it, report.gpkg is written too (detections, ego tracks)
    finding_ids: tuple[str, ...] | None = None  # the history keys (default: as with no previous report)
    reviews: Reviews | None = None  # the decisions that apply (report/review.py)
    hdmap: HDMap | None = None  # with it, the drawings show lane bounds and crosswalks


def _safe_name(iid: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in iid) or "unnamed"


def _dump(obj: Any) -> str:
    return json.dumps(obj, indent=1, sort_keys=False, ensure_ascii=False) + "\n"


def write_report(
    out_dir: str | Path,
    findings: Sequence[Finding],
    frame: MapFrame,
    info: ReportInputs,
    more: Callable[[Path], None] | None = None,
) -> dict[str, Any]:
    """Write summary.json, changes.geojson, intersections/<id>.geojson and report.html into ``out_dir``.

    ``more`` is called with the staging folder after those files, to add files of its own (timing.json,
    fixed_map.osm) before the folder is swapped in: the new report appears whole or not at all. A review.json
    already in ``out_dir`` (a reviewer's, for a rerun of the night) is kept.
    """
    summary = summary_document(findings, info.inputs, info.model, info.config_hash, info.stages_s, info.extra)
    ids = list(info.finding_ids) if info.finding_ids is not None else finding_keys(findings, None)
    reviews = info.reviews or Reviews()
    statuses = [reviews.status(k, f.finding) for k, f in zip(ids, findings, strict=True)]
    gp = info.gpkg or GpkgExtras()
    context = DrawingContext.build(info.hdmap, dict(gp.ego_tracks), [seg for _, _, seg in gp.detections])
    page = PageReview(ids, reviews, report_id(out_dir))
    with atomic_dir(out_dir) as tmp:
        (tmp / "summary.json").write_text(_dump(summary), encoding="utf-8")
        fc_all = changes_feature_collection(findings, frame, ids, statuses)
        (tmp / "changes.geojson").write_text(_dump(fc_all), encoding="utf-8")
        inter = tmp / "intersections"
        inter.mkdir()
        for iid, fc in intersection_feature_collections(findings, frame, ids, statuses).items():
            (inter / f"{_safe_name(iid)}.geojson").write_text(_dump(fc), encoding="utf-8")
        text = render_html(summary, findings, info.snapshots, frame=frame, review=page, context=context)
        (tmp / "report.html").write_text(text, encoding="utf-8")
        if (Path(out_dir) / REVIEW_FILE).is_file():
            shutil.copyfile(Path(out_dir) / REVIEW_FILE, tmp / REVIEW_FILE)
        if info.gpkg is not None:
            write_gpkg(tmp / "report.gpkg", findings, frame, info.gpkg)
        if more is not None:
            more(tmp)
    return summary
