"""Score findings against a stale map's truth (``simulate stale --truth``): what was found, what was flagged.

A moved line counts as found when its finding is "moved" (and its offset error is reported); a deleted line
(the map lacks paint the world has) when a "new" finding lies within ``match_radius_m`` of the true line, or
when the stale map line it was paired with is reported moved onto it; an added line (the map has a line the
world lacks) when it is reported "missing". Unchanged lines flagged moved/missing are false flags; "new"
findings that match no deleted line are false new lines. Changes and lines never observed are counted apart.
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


def score_findings(findings: Sequence[Finding], truth: dict[str, Any], match_radius_m: float = 2.0) -> dict[str, Any]:
    """Counts and rates of found changes, false flags and offset errors."""
    by_id = {f.stop_line_id: f for f in findings if f.stop_line_id is not None}
    news = [f for f in findings if f.finding == "new" and f.observed_xy_m is not None]
    used_new: set[int] = set()
    rows = []
    for ch in truth["changes"]:
        kind = ch["change"]
        sid = ch["stop_line_id"]
        row: dict[str, Any] = {"change": kind, "stop_line_id": sid, "expected": ch["expected_finding"]}
        # The validate issue's target counts moves of at least TARGET_MOVE_M (smaller ones are listed apart).
        row["target"] = kind != "moved" or abs(float(ch.get("offset_m", 0.0))) >= TARGET_MOVE_M
        if kind in ("moved", "added"):
            f = by_id.get(sid)
            row["finding"] = f.finding if f else "absent"
            row["found"] = f is not None and f.finding == ch["expected_finding"]
            row["observed"] = f is not None and f.finding != "unobserved"
            if kind == "moved" and f is not None and f.finding == "moved" and f.observed_xy_m is not None:
                true_xy = _xy(ch["true"])
                if true_xy is not None:
                    err = np.linalg.norm(f.observed_xy_m.mean(axis=0) - true_xy.mean(axis=0))
                    row["offset_error_m"] = round(float(err), 3)
        else:  # deleted: expect a new line at the true place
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
    unchanged = set(truth.get("unchanged_stop_line_ids", []))
    flagged = [sid for sid in sorted(unchanged) if sid in by_id and by_id[sid].finding in ("moved", "missing")]
    observed_unchanged = [sid for sid in unchanged if sid in by_id and by_id[sid].finding != "unobserved"]
    false_new = len(news) - len(used_new)
    found = [r for r in rows if r["found"]]
    observed_rows = [r for r in rows if r.get("observed") is not False]
    errs = [r["offset_error_m"] for r in rows if "offset_error_m" in r]
    target_rows = [r for r in rows if r["target"]]
    return {
        "changes": len(rows),
        "found": len(found),
        "target_changes": len(target_rows),
        "target_found": sum(1 for r in target_rows if r["found"]),
        "found_rate": len(found) / len(rows) if rows else None,
        "found_rate_observed": len(found) / len(observed_rows) if observed_rows else None,
        "unchanged": len(unchanged),
        "unchanged_observed": len(observed_unchanged),
        "false_flags": len(flagged),
        "false_flag_rate": len(flagged) / len(observed_unchanged) if observed_unchanged else None,
        "false_new": false_new,
        "moved_offset_error_m": {"max": max(errs), "mean": float(np.mean(errs))} if errs else None,
        "rows": rows,
        "flagged_unchanged_ids": flagged,
    }
