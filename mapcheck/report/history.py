"""Findings across nights: each change's status against the previous report in the same reports folder.

A night is the UTC date of the latest log time among the night's frames. A change (moved, missing, new) is
``new`` the first night it is reported, ``persisting`` while it stays, ``resolved`` once the line reads as
confirmed or unobserved again (the map was fixed or the change reverted), and ``regressed`` when a resolved change
comes back. Map lines are matched by stop-line id; new lines by their centre, within ``NEW_MATCH_M`` of one
reported before. The record of every change ever reported is carried from report to report (summary.json
``history``), with ``first_seen``, ``last_seen`` and ``nights_seen``. The key is also the finding id that reviews
(report/review.py) name.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from mapcheck.changes.findings import Finding, night_of_ns

CHANGES = ("moved", "missing", "new")
NEW_MATCH_M = 3.0


def night_of(stamps_ns: Iterable[int]) -> str:
    """The UTC date (YYYY-MM-DD) of the latest stamp; "" when there is none."""
    latest = max(stamps_ns, default=None)
    return "" if latest is None else night_of_ns(latest)


def previous_report(out_dir: Path) -> dict[str, Any] | None:
    """The summary.json of the report before ``out_dir`` in its folder (by name), or None."""
    before = earlier_reports(out_dir)
    if not before:
        return None
    try:
        doc = json.loads((before[-1] / "summary.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return {**doc, "_name": before[-1].name} if isinstance(doc, dict) else None


def earlier_reports(out_dir: Path) -> list[Path]:
    """The report folders before ``out_dir`` in its folder (by name, oldest first) that hold a summary.json."""
    parent = out_dir.parent
    if not parent.is_dir():
        return []
    return sorted(p for p in parent.iterdir() if p.is_dir() and p.name < out_dir.name
                  and not p.name.startswith(".") and (p / "summary.json").is_file())


def _centre(f: Finding) -> tuple[float, float]:
    cx, cy = f.centre_xy_m
    return (round(cx, 2), round(cy, 2))


def _key(f: Finding, old_new: Sequence[dict[str, Any]]) -> str:
    if f.stop_line_id is not None:
        return f"line:{f.stop_line_id}"
    cx, cy = _centre(f)
    for rec in old_new:
        ox, oy = rec["centre_m"]
        if math.hypot(cx - ox, cy - oy) <= NEW_MATCH_M:
            return str(rec["key"])
    return f"new:{cx:.1f},{cy:.1f}"


def _old_records(previous: dict[str, Any] | None) -> dict[str, dict[str, Any]]:
    prev_hist = (previous or {}).get("history") or {}
    return {str(r["key"]): r for r in prev_hist.get("findings", []) if isinstance(r, dict) and "key" in r}


def finding_keys(findings: Sequence[Finding], previous: dict[str, Any] | None) -> list[str]:
    """Each finding's identity across nights (``line:<id>``, or a new line's ``new:<x>,<y>``), the finding id."""
    old = _old_records(previous)
    old_new = [r for r in old.values() if str(r["key"]).startswith("new:") and "centre_m" in r]
    return [_key(f, old_new) for f in findings]


def track(findings: Sequence[Finding], previous: dict[str, Any] | None, night: str) -> dict[str, Any]:
    """summary.json ``history``: every change's record and what changed since the previous report."""
    old = _old_records(previous)
    records: dict[str, dict[str, Any]] = {}
    for f, key in zip(findings, finding_keys(findings, previous), strict=True):
        rec = old.get(key)
        if f.finding in CHANGES:
            counted = rec is not None and rec.get("last_seen") == night  # a second run of the same night
            status = "new" if rec is None else ("regressed" if rec["status"] == "resolved" else "persisting")
            if counted and rec is not None and rec["status"] in ("new", "regressed"):
                status = rec["status"]
            records[key] = {
                "key": key, "stop_line_id": f.stop_line_id, "intersection_id": f.intersection_id,
                "finding": f.finding, "status": status, "centre_m": list(_centre(f)),
                "first_seen": night if rec is None or status == "regressed" else rec["first_seen"],
                "last_seen": night,
                "nights_seen": (0 if rec is None or status == "regressed" else int(rec["nights_seen"]))
                + (0 if counted else 1),
            }
        elif rec is not None and rec["status"] != "resolved":
            records[key] = {**rec, "status": "resolved", "finding": f.finding, "resolved_on": night}
    for key, rec in old.items():  # changes of lines no longer in the map: resolved by the map's fix
        if key not in records:
            records[key] = rec if rec["status"] == "resolved" else {**rec, "status": "resolved", "resolved_on": night}
    ordered = [records[k] for k in sorted(records)]
    since: dict[str, Any] = {s: [r["key"] for r in ordered if r["status"] == s] for s in ("new", "regressed")}
    since["resolved"] = [r["key"] for r in ordered
                         if r["status"] == "resolved" and old.get(r["key"], {}).get("status") != "resolved"]
    return {
        "night": night,
        "previous_report": (previous or {}).get("_name"),
        "since_last_night": {**since, "persisting": sum(r["status"] == "persisting" for r in ordered)},
        "findings": ordered,
    }
