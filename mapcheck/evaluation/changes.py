"""Score findings against a stale map's truth (``simulate stale --truth``): what was found, what was flagged.

A moved line counts as found when its finding is "moved" (and its offset error is reported); a deleted line
(the map lacks paint the world has) when a "new" finding lies within ``match_radius_m`` of the true line, or
when the stale map line it was paired with is reported moved onto it; an added line (the map has a line the
world lacks) when it is reported "missing". Unchanged lines flagged moved/missing are false flags; "new"
findings that match no deleted line are false new lines. Changes and lines never observed are counted apart.

Changes of painted lines drawn as several map lines (truth entries with a ``group``) are scored per map line
(``rows``) and counted once per change (``changes``, ``found``, ``change_rows``): a moved group is found when
every member is reported moved, and a member's offset error is taken to the nearest painted member's true
place (validate places an unpainted twin onto its twin's paint); a deleted group is one painted line, found
when a "new" finding lies within ``match_radius_m`` of any member (each member takes its nearest unused one,
so a painted line reported in pieces is no false new line).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from mapcheck.changes.findings import Finding
from mapcheck.typing import FloatArray


def _xy(geom: dict[str, Any] | None) -> FloatArray | None:
    if not geom:
        return None
    return np.asarray(geom.get("map_xy_m") or geom.get("xy_m"), dtype=np.float64)


TARGET_MOVE_M = 1.0


def _target(ch: dict[str, Any]) -> bool:
    """The validate issue's target counts moves of at least TARGET_MOVE_M (smaller ones are listed apart).

    A group's move counts by ``paint_offset_m``: how far its nearest member lies from the paint.
    """
    return ch["change"] != "moved" or abs(float(ch.get("paint_offset_m", ch.get("offset_m", 0.0)))) >= TARGET_MOVE_M


def _changes(truth: dict[str, Any]) -> list[list[dict[str, Any]]]:
    """Truth entries, one list per change (a group's members together), in truth order."""
    out: dict[tuple[str, tuple[int, ...]], list[dict[str, Any]]] = {}
    for ch in truth["changes"]:
        out.setdefault((ch["change"], tuple(ch.get("group") or [ch["stop_line_id"]])), []).append(ch)
    return list(out.values())


def _line_row(ch: dict[str, Any], by_id: dict[int, Finding], paint_xy: list[FloatArray]) -> dict[str, Any]:
    """A moved or added map line's row; the offset error is to the nearest of ``paint_xy`` (true centres)."""
    sid = ch["stop_line_id"]
    row: dict[str, Any] = {"change": ch["change"], "stop_line_id": sid, "expected": ch["expected_finding"]}
    row["target"] = _target(ch)
    f = by_id.get(sid)
    row["finding"] = f.finding if f else "absent"
    row["found"] = f is not None and f.finding == ch["expected_finding"]
    row["observed"] = f is not None and f.finding != "unobserved"
    if ch["change"] == "moved" and f is not None and f.finding == "moved" and f.observed_xy_m is not None:
        if paint_xy:
            err = min(np.linalg.norm(f.observed_xy_m.mean(axis=0) - c) for c in paint_xy)
            row["offset_error_m"] = round(float(err), 3)
    return row


def _deleted_rows(
    members: list[dict[str, Any]], news: list[Finding], used_new: set[int], match_radius_m: float
) -> list[dict[str, Any]]:
    """Rows of a deleted line (or group): each member takes the nearest unused "new" finding within range."""
    rows = []
    for ch in members:
        row: dict[str, Any] = {"change": "deleted", "stop_line_id": ch["stop_line_id"], "expected": "new"}
        row["target"] = True
        true_xy = _xy(ch["true"])
        assert true_xy is not None
        c = true_xy.mean(axis=0)
        best, best_d = -1, match_radius_m
        for k, nf in enumerate(news):
            assert nf.observed_xy_m is not None
            d = float(np.linalg.norm(nf.observed_xy_m.mean(axis=0) - c))
            if k not in used_new and d <= best_d:
                best, best_d = k, d
        if best >= 0:
            used_new.add(best)
            row.update(finding="new", found=True, observed=True, position_error_m=round(best_d, 3))
        else:
            row.update(finding="not found", found=False, observed=None)
        rows.append(row)
    if len(rows) > 1 and any(r["found"] for r in rows):  # one painted line: found once is found
        for r in rows:
            if not r["found"]:
                r.update(finding="new (group)", found=True, observed=True)
    return rows


def _change_row(members: list[dict[str, Any]], rows: list[dict[str, Any]]) -> dict[str, Any]:
    ch = members[0]
    found = any(r["found"] for r in rows) if ch["change"] == "deleted" else all(r["found"] for r in rows)
    obs = [r["observed"] for r in rows]
    observed = True if True in obs else (None if None in obs else False)
    return {
        "change": ch["change"],
        "stop_line_ids": [r["stop_line_id"] for r in rows],
        "expected": ch["expected_finding"],
        "found": found,
        "observed": observed,
        "target": _target(ch),
    }


def score_findings(findings: Sequence[Finding], truth: dict[str, Any], match_radius_m: float = 2.0) -> dict[str, Any]:
    """Counts and rates of found changes (a group once), false flags and offset errors."""
    by_id = {f.stop_line_id: f for f in findings if f.stop_line_id is not None}
    news = [f for f in findings if f.finding == "new" and f.observed_xy_m is not None]
    used_new: set[int] = set()
    rows: list[dict[str, Any]] = []
    change_rows = []
    for members in _changes(truth):
        if members[0]["change"] == "deleted":
            mrows = _deleted_rows(members, news, used_new, match_radius_m)
        else:
            painted = [c for c in members if c.get("painted", True)] or members
            paint_xy = [xy.mean(axis=0) for xy in (_xy(c["true"]) for c in painted) if xy is not None]
            mrows = [_line_row(ch, by_id, paint_xy) for ch in members]
        if len(members) > 1:
            for r in mrows:
                r["group"] = [c["stop_line_id"] for c in members]
        rows += mrows
        change_rows.append(_change_row(members, mrows))
    unchanged = set(truth.get("unchanged_stop_line_ids", []))
    flagged = [sid for sid in sorted(unchanged) if sid in by_id and by_id[sid].finding in ("moved", "missing")]
    observed_unchanged = [sid for sid in unchanged if sid in by_id and by_id[sid].finding != "unobserved"]
    found = [r for r in change_rows if r["found"]]
    observed_rows = [r for r in change_rows if r["observed"] is not False]
    errs = [r["offset_error_m"] for r in rows if "offset_error_m" in r]
    target_rows = [r for r in change_rows if r["target"]]
    return {
        "changes": len(change_rows),
        "found": len(found),
        "observed_changes": len(observed_rows),
        "map_line_changes": len(rows),
        "target_changes": len(target_rows),
        "target_found": sum(1 for r in target_rows if r["found"]),
        "found_rate": len(found) / len(change_rows) if change_rows else None,
        "found_rate_observed": len(found) / len(observed_rows) if observed_rows else None,
        "unchanged": len(unchanged),
        "unchanged_observed": len(observed_unchanged),
        "false_flags": len(flagged),
        "false_flag_rate": len(flagged) / len(observed_unchanged) if observed_unchanged else None,
        "false_new": len(news) - len(used_new),
        "moved_offset_error_m": {"max": max(errs), "mean": float(np.mean(errs))} if errs else None,
        "rows": rows,
        "change_rows": change_rows,
        "flagged_unchanged_ids": flagged,
    }
