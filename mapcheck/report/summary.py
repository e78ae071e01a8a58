"""summary.json: counts, inputs with hashes, model and config hashes, an issues list and the skipped logs.

The ``issues`` list has the shape of Autoware's lanelet2 map validator output (``issue_code``,
``severity``, ``primitive``, ``id``, ``message``) so tools that parse that output read ours too. It holds the
findings that are not 'confirmed' and, after them, the logs' issues (``primitive`` "log", ``issue_code``
"log.<kind>", plus ``log``, ``kind``, ``topic`` and ``time``), then one ``log.channel_missing`` warning per
sensor group a log did not supply (report/channels.py; the log's ``channels`` object in ``inputs`` has the
counts). ``skipped_logs`` lists the logs the run did not use, each with the kind and the one-line reason.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from typing import Any

from mapcheck.changes.findings import FINDINGS, Finding
from mapcheck.report.channels import channel_issues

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


LOG_SEVERITY = {"info": "Info", "warning": "Warning", "error": "Error"}


def log_issues_list(inputs: dict[str, Any]) -> list[dict[str, Any]]:
    """Autoware-validator-shaped issues for the logs' issues (``inputs["logs"][k]["issues"]``), each naming its log."""
    out = []
    for entry in inputs.get("logs", []):
        for i in entry.get("issues", []):
            if not isinstance(i, dict):
                i = {"kind": "unknown", "severity": "warning", "message": str(i)}
            kind = str(i.get("kind") or "unknown")
            out.append(
                {
                    "issue_code": f"log.{kind}",
                    "severity": LOG_SEVERITY.get(str(i.get("severity")), "Warning"),
                    "primitive": "log",
                    "id": None,
                    "log": entry.get("name"),
                    "kind": kind,
                    "message": str(i.get("message", "")),
                    "topic": i.get("topic"),
                    "time": i.get("time"),
                }
            )
    return out


def skipped_logs(inputs: dict[str, Any]) -> list[dict[str, Any]]:
    """The logs the run did not use: ``{"log", "kind", "reason"}`` each (from ``inputs["logs"][k]["skipped"]``)."""
    return [
        {"log": e.get("name"), "kind": e["skipped"].get("kind"), "reason": e["skipped"].get("reason")}
        for e in inputs.get("logs", [])
        if isinstance(e.get("skipped"), dict)
    ]


def _short(text: str, limit: int = 160) -> str:
    one = " ".join(str(text).split())
    return one if len(one) <= limit else one[: limit - 3] + "..."


def _plural(n: int, word: str) -> str:
    return f"{n} {word}{'' if n == 1 else 's'}"


def log_issue_lines(summary: dict[str, Any]) -> list[str]:
    """One console line per skipped or damaged log (its warnings and errors), from a summary document.

    ``"drive0.mcap: skipped: <reason>"``, ``"drive1.mcap: 1 error, 2 warnings (log_truncated: ...)"``.
    """
    skipped = {s.get("log"): s for s in summary.get("skipped_logs", [])}
    by_log: dict[Any, list[dict[str, Any]]] = {}
    for i in summary.get("issues", []):
        if i.get("primitive") == "log" and i.get("severity") in ("Warning", "Error"):
            by_log.setdefault(i.get("log"), []).append(i)
    lines = []
    for log in dict.fromkeys([*skipped, *by_log]):
        skip = skipped.get(log)
        rest = [i for i in by_log.get(log, []) if skip is None or i.get("kind") != skip.get("kind")]
        n_err = sum(i["severity"] == "Error" for i in rest)
        n_warn = len(rest) - n_err
        counts = ", ".join(c for c in (_plural(n_err, "error") if n_err else "",
                                        _plural(n_warn, "warning") if n_warn else "") if c)
        first = next((i for i in rest if i["severity"] == "Error"), rest[0]) if rest else None
        detail = f"{counts} ({first['kind']}: {_short(first['message'])})" if first is not None else ""
        if skip is not None:
            lines.append(f"{log}: skipped: {_short(str(skip.get('reason')), 240)}" + (f"; {detail}" if detail else ""))
        else:
            lines.append(f"{log}: {detail}")
    return lines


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
        "issues": issues_list(findings) + log_issues_list(inputs) + channel_issues(inputs),
        "skipped_logs": skipped_logs(inputs),
    }
    if stages_s is not None:
        doc["stages_s"] = {k: round(v, 3) for k, v in stages_s.items()}
    if extra:
        doc.update(extra)
    return doc
