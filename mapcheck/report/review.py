"""Reviewer decisions on findings (review.json) and what they change: the fixed map, the next night, the exit code.

A review is ``{"format": "mapcheck.review/1", "report": <report folder name>, "decisions": {<finding id>:
{"decision": "accept" | "reject", "note": "...", "reviewer": "...", "finding": <kind reviewed>}}}`` (``finding``
is optional). A finding id is the history's identity (report/history.py): ``line:<stop line id>``, or
``new:<x>,<y>`` for a line the map lacks, matched across nights within ``NEW_MATCH_M``. A decision applies to a
finding of that id and, when it names one, of that kind only (a line rejected as moved that later reads as missing
is undecided again). Decisions are read, later ones winning, from the previous report's history (decisions carry
from night to night), the previous report folder's review.json, this report folder's own review.json (a rerun of
the night) and ``validate --review FILE``.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mapcheck.changes.findings import Finding
from mapcheck.errors import InputError, InputNotFoundError
from mapcheck.io import write_text_atomic
from mapcheck.report.history import CHANGES, finding_keys, track

REVIEW_FORMAT = "mapcheck.review/1"
REVIEW_FILE = "review.json"
VERBS = {"accept": "accepted", "reject": "rejected"}
_FIX = "fix it (mapcheck review REPORT_DIR writes a valid one) or move it away"


@dataclass(frozen=True)
class Decision:
    """One reviewer decision; ``finding`` the kind it was made on (None: any), ``source`` where it was read."""

    decision: str  # accept | reject
    note: str = ""
    reviewer: str = ""
    finding: str | None = None
    report: str = ""
    source: str = ""

    def as_json(self) -> dict[str, Any]:
        """The decision as review.json holds it."""
        doc: dict[str, Any] = {"decision": self.decision, "note": self.note, "reviewer": self.reviewer}
        if self.finding is not None:
            doc["finding"] = self.finding
        return doc


@dataclass(frozen=True)
class Reviews:
    """The decisions that apply to a run, by finding id, and the review files they were read from."""

    decisions: dict[str, Decision] = field(default_factory=dict)
    files: tuple[str, ...] = ()

    def status(self, key: str, finding: str) -> str | None:
        """"accepted", "rejected" or None (no decision, not a change, or a decision on another kind)."""
        d = self.decisions.get(key)
        if d is None or finding not in CHANGES or (d.finding is not None and d.finding != finding):
            return None
        return VERBS[d.decision]


def _short(v: object, limit: int = 60) -> str:
    text = repr(v)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def read_review(path: str | Path) -> tuple[str, dict[str, Decision]]:
    """(report, decisions) of a review file; InputError naming the file when it is not a valid review."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        raise InputNotFoundError("no such review file", where=str(p), hint="pass --review a review.json") from exc
    except (OSError, UnicodeError) as exc:
        raise InputError(f"cannot read the review ({getattr(exc, 'strerror', None) or exc})", where=str(p),
                         hint=_FIX) from exc
    try:
        doc = json.loads(text)
    except ValueError as exc:
        raise InputError(f"the review is not JSON ({exc})", where=str(p), hint=_FIX) from exc
    if not isinstance(doc, dict) or doc.get("format") != REVIEW_FORMAT:
        raise InputError(f"the file is not a {REVIEW_FORMAT} review", where=str(p), hint=_FIX)
    raw = doc.get("decisions")
    if not isinstance(raw, dict):
        raise InputError('the review has no "decisions" object', where=str(p), hint=_FIX)
    report = str(doc.get("report") or "")
    out: dict[str, Decision] = {}
    for key, d in raw.items():
        if not isinstance(d, dict) or d.get("decision") not in VERBS:
            raise InputError(f'the decision on {_short(key)} is not "accept" or "reject"', where=str(p), hint=_FIX)
        kind = d.get("finding")
        out[str(key)] = Decision(str(d["decision"]), str(d.get("note") or ""), str(d.get("reviewer") or ""),
                                 kind if kind in CHANGES else None, report, str(p))
    return report, out


def review_document(report: str, decisions: dict[str, Decision]) -> dict[str, Any]:
    """review.json's document (decisions sorted by id)."""
    return {"format": REVIEW_FORMAT, "report": report,
            "decisions": {k: decisions[k].as_json() for k in sorted(decisions)}}


def report_id(report_dir: str | Path) -> str:
    """The id a review names its report by: the report folder's name (the night, in a nightly layout)."""
    return Path(report_dir).resolve().name


def _from_history(previous: dict[str, Any] | None) -> dict[str, Decision]:
    """The decisions the previous report's history carries (``review`` and ``review_detail`` of its records)."""
    recs = ((previous or {}).get("history") or {}).get("findings") or []
    out: dict[str, Decision] = {}
    for r in recs:
        if not isinstance(r, dict) or "key" not in r or r.get("review") not in VERBS.values():
            continue
        raw = r.get("review_detail")
        det: dict[str, Any] = raw if isinstance(raw, dict) else {}
        kind = det.get("finding")
        out[str(r["key"])] = Decision("accept" if r["review"] == "accepted" else "reject", str(det.get("note", "")),
                                      str(det.get("reviewer", "")), kind if kind in CHANGES else None,
                                      str(det.get("report", "")), "history")
    return out


def gather_reviews(out_dir: str | Path, previous: dict[str, Any] | None, explicit: str | Path | None) -> Reviews:
    """The decisions for the report at ``out_dir``: history, then the review files (see the module's docstring).

    ``previous`` is history.previous_report's document (its ``_name`` names the folder beside ``out_dir``).
    """
    out = Path(out_dir)
    paths = [out.parent / str(previous["_name"]) / REVIEW_FILE] if previous and previous.get("_name") else []
    paths = [p for p in (*paths, out / REVIEW_FILE) if p.is_file()]
    if explicit is not None:
        paths.append(Path(explicit))
    decisions = _from_history(previous)
    files: list[str] = []
    for p in paths:
        if str(p) not in files:
            decisions.update(read_review(p)[1])
            files.append(str(p))
    return Reviews(decisions, tuple(files))


def review_block(findings: Sequence[Finding], keys: Sequence[str], reviews: Reviews) -> dict[str, Any]:
    """summary.json ``review``: where the decisions came from, counts, and the changes' ids by decision.

    ``stale``: decided on another kind of finding; ``unmatched``: decided in a file, not among tonight's changes.
    """
    status = {k: reviews.status(k, f.finding) for k, f in zip(keys, findings, strict=True) if f.finding in CHANGES}
    by = {s: sorted(k for k, v in status.items() if v == s) for s in ("accepted", "rejected")}
    undecided = sorted(k for k, v in status.items() if v is None)
    return {
        "source": reviews.files[-1] if reviews.files else None,
        "files": list(reviews.files),
        "counts": {"accepted": len(by["accepted"]), "rejected": len(by["rejected"]), "undecided": len(undecided)},
        **by,
        "stale": [k for k in undecided if k in reviews.decisions],
        "unmatched": sorted(k for k, d in reviews.decisions.items() if k not in status and d.source != "history"),
    }


def reviewed_history(
    findings: Sequence[Finding], previous: dict[str, Any] | None, night: str, reviews: Reviews
) -> tuple[list[str], dict[str, Any]]:
    """The findings' ids, and summary.json's ``history`` (each decided change with ``review``) and ``review``."""
    keys = finding_keys(findings, previous)
    hist = track(findings, previous, night)
    records = {r["key"]: r for r in hist["findings"]}
    for f, key in zip(findings, keys, strict=True):
        rec, st = records.get(key), reviews.status(key, f.finding)
        if rec is None or f.finding not in CHANGES:
            continue
        rec.pop("review", None)
        rec.pop("review_detail", None)
        if st is not None:
            d = reviews.decisions[key]
            rec["review"] = st
            rec["review_detail"] = {"finding": d.finding or f.finding, "note": d.note, "reviewer": d.reviewer,
                                    "report": d.report, "source": d.source}
    return keys, {"history": hist, "review": review_block(findings, keys, reviews)}


def not_rejected(findings: Sequence[Finding], keys: Sequence[str], reviews: Reviews) -> list[Finding]:
    """The findings ``--write-fixed-map`` applies: all but the rejected ones (undecided ones are applied)."""
    return [f for f, k in zip(findings, keys, strict=True) if reviews.status(k, f.finding) != "rejected"]


def changes_left(findings: Iterable[Any], summary: dict[str, Any]) -> int:
    """The moved / missing / new findings that no review rejected: what ``--fail-on-change`` counts."""
    rejected = (summary.get("review") or {}).get("rejected") or []
    return sum(f.finding in CHANGES for f in findings) - len(rejected)


def report_changes(report_dir: str | Path) -> dict[str, str]:
    """A report folder's changes, finding id -> kind (changes.geojson's ``finding_id``; else summary.json's history)."""
    rd = Path(report_dir)
    if not (rd / "summary.json").is_file():
        raise InputNotFoundError("not a mapcheck report folder (no summary.json)", where=str(rd),
                                 hint="pass a folder that mapcheck validate wrote")
    try:
        summary = json.loads((rd / "summary.json").read_text(encoding="utf-8"))
        geo = rd / "changes.geojson"
        fc = json.loads(geo.read_text(encoding="utf-8")) if geo.is_file() else {}
    except (OSError, ValueError) as exc:
        raise InputError(f"cannot read the report ({exc})", where=str(rd),
                         hint="rerun mapcheck validate for it") from exc
    out: dict[str, str] = {}
    for feat in fc.get("features", []) if isinstance(fc, dict) else []:
        p = feat.get("properties") or {}
        if p.get("finding") in CHANGES and p.get("finding_id"):
            out[str(p["finding_id"])] = str(p["finding"])
    hist = (summary.get("history") or {}) if isinstance(summary, dict) else {}
    if not out:  # a report written before finding ids were in changes.geojson
        for r in hist.get("findings", []):
            current = r.get("last_seen") == hist.get("night") and r.get("status") != "resolved"
            if current and r.get("finding") in CHANGES:
                out[str(r["key"])] = str(r["finding"])
    return out


def _id(text: str) -> str:
    """A finding id as typed: a bare stop-line id means ``line:<id>``."""
    t = text.strip()
    return f"line:{t}" if t.isdigit() else t


def write_review(
    report_dir: str | Path, accept: Sequence[str], reject: Sequence[str], note: str = "", reviewer: str = ""
) -> tuple[Path, dict[str, Any]]:
    """Record decisions in ``report_dir``/review.json (merged with the decisions already there), atomically.

    Every id must be one of the report's changes (InputError naming the report otherwise).
    """
    rd = Path(report_dir)
    known = report_changes(rd)
    wanted = [(_id(i), "accept") for i in accept] + [(_id(i), "reject") for i in reject]
    if not wanted:
        raise InputError("nothing to record", where=str(rd), hint="pass --accept ID or --reject ID")
    both = sorted({i for i, v in wanted if v == "accept"} & {i for i, v in wanted if v == "reject"})
    if both:
        raise InputError(f"finding {_short(both[0])} is both accepted and rejected", hint="pass each id once")
    for fid, _ in wanted:
        if fid not in known:
            ids = ", ".join(sorted(known)[:6]) + (", ..." if len(known) > 6 else "")
            raise InputError(f"unknown finding id {_short(fid)}", where=str(rd / "changes.geojson"),
                             hint=f"pass one of the report's changes ({ids or 'it has none'})")
    path = rd / REVIEW_FILE
    decisions = read_review(path)[1] if path.is_file() else {}
    for fid, verb in wanted:
        decisions[fid] = Decision(verb, note, reviewer, known[fid])
    doc = review_document(report_id(rd), decisions)
    write_text_atomic(path, json.dumps(doc, indent=1, ensure_ascii=False) + "\n")
    return path, doc
