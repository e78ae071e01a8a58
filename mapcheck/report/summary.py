"""summary.json: counts, inputs with hashes, model and config hashes, and an issues list.

The ``issues`` list has the shape of Autoware's lanelet2 map validator output (``issue_code``,
``severity``, ``primitive``, ``id``, ``message``) so tools that parse that output read ours too.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from typing import Any

from mapcheck.changes.findings import FINDINGS, Finding

ISSUE_CODES: dict[str, tuple[str, str]] = {
    "moved": ("stop_line.moved", "Error"),
    "missing": ("stop_line.missing", "Error"),
    "new": ("stop_line.new", "Error"),
    "unobserved": ("stop_line.unobserved", "Info"),
}


def _message(f: Finding) -> str:
    if f.finding == "moved":
        return (
            f"stop line {f.stop_line_id} is {f.offset_m:.2f} m from its map position "
            f"(offset x {f.offset_xy_m[0]:+.2f} m, y {f.offset_xy_m[1]:+.2f} m, angle {f.angle_deg:+.1f} deg); "
            f"confidence {f.confidence:.2f}"
        )
    if f.finding == "missing":
        return (
            f"stop line {f.stop_line_id} was in view {f.observations} times and detected {f.detections} times; "
            f"the paint looks gone (confidence {f.confidence:.2f})"
        )
    if f.finding == "new":
        return (
            f"a stop line the map lacks was detected in {f.detections} of {f.observations} frames in view "
            f"(confidence {f.confidence:.2f})"
        )
    return f"stop line {f.stop_line_id}: too little evidence ({f.observations} observations; {f.note})"


def issues_list(findings: Sequence[Finding]) -> list[dict[str, Any]]:
    """Autoware-validator-shaped issues for every finding that is not 'confirmed'."""
    out = []
    for f in findings:
        if f.finding not in ISSUE_CODES:
            continue
        code, severity = ISSUE_CODES[f.finding]
        out.append(
            {
                "issue_code": code,
                "severity": severity,
                "primitive": "linestring",
                "id": f.stop_line_id,
                "intersection_id": f.intersection_id,
                "message": _message(f),
            }
        )
    return out


def summary_document(
    findings: Sequence[Finding],
    inputs: dict[str, Any],
    model: dict[str, Any],
    config_hash: str,
    stages_s: dict[str, float] | None = None,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The whole summary.json document (deterministic for the same inputs; timings go in ``stages_s``)."""
    counts = Counter(f.finding for f in findings)
    per_int: dict[str, dict[str, int]] = {}
    for f in findings:
        d = per_int.setdefault(f.intersection_id, dict.fromkeys(FINDINGS, 0))
        d[f.finding] += 1
    doc: dict[str, Any] = {
        "schema": "mapcheck.report/1",
        "counts": {k: counts.get(k, 0) for k in FINDINGS},
        "intersections": dict(sorted(per_int.items())),
        "inputs": inputs,
        "model": model,
        "config_hash": config_hash,
        "issues": issues_list(findings),
    }
    if stages_s is not None:
        doc["stages_s"] = {k: round(v, 3) for k, v in stages_s.items()}
    if extra:
        doc.update(extra)
    return doc
