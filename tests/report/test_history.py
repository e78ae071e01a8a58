"""Findings across nights: new, persisting, resolved and regressed against the previous report."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from mapcheck.changes.findings import Finding
from mapcheck.report.history import night_of, previous_report, track


def _line(sid: int, finding: str) -> Finding:
    xy = np.array([[float(sid), 0.0], [float(sid), 3.0]])
    return Finding(finding=finding, stop_line_id=sid, intersection_id=f"int-{sid}", confidence=0.99, observations=9,
                   detections=8, map_xy_m=xy, observed_xy_m=xy + 1.0 if finding == "moved" else xy)


def _new(x: float) -> Finding:
    return Finding(finding="new", stop_line_id=None, intersection_id="int-1", confidence=0.99, observations=9,
                   detections=9, map_xy_m=None, observed_xy_m=np.array([[x, 10.0], [x + 3.0, 10.0]]))


def _by_key(h: dict[str, Any]) -> dict[str, dict[str, Any]]:
    return {r["key"]: r for r in h["findings"]}


def test_statuses_over_four_nights() -> None:
    n1 = track([_line(5, "moved"), _line(6, "confirmed"), _new(20.0)], None, "2026-12-01")
    assert n1["since_last_night"] == {"new": ["line:5", "new:21.5,10.0"], "regressed": [], "resolved": [],
                                      "persisting": 0}
    prev = {"history": n1, "_name": "2026-12-01"}
    n2 = track([_line(5, "moved"), _line(6, "confirmed"), _new(20.4)], prev, "2026-12-02")  # same paint, 0.4 m off
    r2 = _by_key(n2)
    assert r2["line:5"]["status"] == "persisting" and r2["line:5"]["nights_seen"] == 2
    assert r2["new:21.5,10.0"]["status"] == "persisting" and r2["line:5"]["first_seen"] == "2026-12-01"
    assert "line:6" not in r2 and n2["previous_report"] == "2026-12-01"
    n3 = track([_line(5, "confirmed"), _new(20.0)], {"history": n2}, "2026-12-03")  # the map was fixed
    r3 = _by_key(n3)
    assert r3["line:5"]["status"] == "resolved" and n3["since_last_night"]["resolved"] == ["line:5"]
    assert r3["new:21.5,10.0"]["nights_seen"] == 3
    n4 = track([_line(5, "missing"), _new(20.0)], {"history": n3}, "2026-12-04")
    r4 = _by_key(n4)
    assert r4["line:5"]["status"] == "regressed" and r4["line:5"]["first_seen"] == "2026-12-04"
    assert n4["since_last_night"]["regressed"] == ["line:5"] and n4["since_last_night"]["resolved"] == []


def test_a_second_run_of_the_same_night_does_not_count_twice() -> None:
    n1 = track([_line(5, "moved")], None, "2026-12-01")
    again = track([_line(5, "moved")], {"history": n1}, "2026-12-01")
    assert _by_key(again)["line:5"]["status"] == "new" and _by_key(again)["line:5"]["nights_seen"] == 1


def test_a_change_whose_line_left_the_map_is_resolved() -> None:
    n1 = track([_line(5, "missing")], None, "2026-12-01")
    n2 = track([_line(6, "confirmed")], {"history": n1}, "2026-12-02")  # line 5 was deleted from the map
    assert _by_key(n2)["line:5"]["status"] == "resolved" and n2["since_last_night"]["resolved"] == ["line:5"]


def test_the_previous_report_is_the_latest_earlier_folder(tmp_path: Path) -> None:
    for name in ("2026-12-01", "2026-12-02", "2026-12-04", ".2026-12-03.tmp"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "summary.json").write_text(json.dumps({"name": name}))
    (tmp_path / "store").mkdir()
    assert previous_report(tmp_path / "2026-12-03")["name"] == "2026-12-02"  # type: ignore[index]
    assert previous_report(tmp_path / "2026-12-01") is None
    assert night_of([1_700_000_000_000_000_000, 1_700_090_000_000_000_000]) == "2023-11-15"
    assert night_of([]) == ""
