"""Reviews: ``mapcheck review`` writes review.json; the report, ``--write-fixed-map`` and the next night honour it.

The nights run the real ``mapcheck validate`` (model load, screening, decisions, report) on crafted per-log results
(the crossing fixture's drives, stamped on the night), so no log is replayed.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mapcheck.cli import main
from mapcheck.errors import InputError
from mapcheck.hdmap import load_map
from mapcheck.model.checkpoint import DEFAULT_CHECKPOINT, checkpoint_paths
from mapcheck.report import write_report
from mapcheck.report.review import REVIEW_FORMAT, Decision, Reviews, read_review
from mapcheck.validate.process import LogResult

from ..changes.test_decide import _frames
from ..hdmap.osm_fixtures import OsmBuilder, crossing
from ..logs.helpers import write_log
from .review_fixtures import crossing_findings
from .test_report import _info

needs_model = pytest.mark.skipif(not checkpoint_paths(DEFAULT_CHECKPOINT)[0].is_file(),
                                 reason="the default checkpoint is not installed")


def _ids(report: Path) -> dict[str, str]:
    """finding kind -> finding id of a report's changes (one of each kind in these fixtures)."""
    fc = json.loads((report / "changes.geojson").read_text())
    return {f["properties"]["finding"]: f["properties"]["finding_id"] for f in fc["features"]
            if f["properties"]["finding"] in ("moved", "missing", "new")}


def _one_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, lines
    return lines[0]


def test_review_writes_a_valid_review_json(tmp_path: Path) -> None:
    c = crossing_findings(tmp_path)
    findings, hdmap = c.findings, c.hdmap
    out = tmp_path / "2026-12-01"
    write_report(out, findings, hdmap.frame, _info())
    ids = _ids(out)
    moved_sid = ids["moved"].split(":")[1]
    assert main(["review", str(out), "--accept", moved_sid, "--reject", ids["missing"], "--note", "paint <gone>",
                 "--reviewer", "ana"]) == 0
    doc = json.loads((out / "review.json").read_text())
    assert doc["format"] == REVIEW_FORMAT and doc["report"] == "2026-12-01"
    assert doc["decisions"] == {
        ids["moved"]: {"decision": "accept", "note": "paint <gone>", "reviewer": "ana", "finding": "moved"},
        ids["missing"]: {"decision": "reject", "note": "paint <gone>", "reviewer": "ana", "finding": "missing"},
    }
    assert main(["review", str(out), "--reject", ids["new"]]) == 0  # merged with the decisions already there
    report, decisions = read_review(out / "review.json")
    assert report == "2026-12-01" and sorted(decisions) == sorted(ids.values())
    assert decisions[ids["new"]].decision == "reject" and decisions[ids["moved"]].reviewer == "ana"
    assert [p.name for p in out.iterdir() if p.name.startswith(".")] == []


def test_unknown_or_bad_ids_are_one_line_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    c = crossing_findings(tmp_path)
    findings, hdmap = c.findings, c.hdmap
    out = tmp_path / "rep"
    write_report(out, findings, hdmap.frame, _info())
    ids = _ids(out)
    capsys.readouterr()
    assert main(["review", str(out), "--accept", "line:999999"]) == 2
    line = _one_line(capsys.readouterr().err)
    assert "unknown finding id 'line:999999'" in line and str(out / "changes.geojson") in line
    assert ids["moved"] in line  # says which ids there are
    assert not (out / "review.json").exists()
    assert main(["review", str(out), "--accept", ids["new"], "--reject", ids["new"]]) == 2
    assert "both accepted and rejected" in _one_line(capsys.readouterr().err)
    assert main(["review", str(tmp_path / "nothing-here"), "--accept", ids["new"]]) == 2
    assert "not a mapcheck report folder" in _one_line(capsys.readouterr().err)
    (out / "review.json").write_text('{"format": "something/else"}')
    assert main(["review", str(out), "--accept", ids["new"]]) == 2
    line = _one_line(capsys.readouterr().err)
    assert str(out / "review.json") in line and "mapcheck review" in line
    (out / "review.json").write_text('{"format": "mapcheck.review/1", "decisions": {"x\\ny": {"decision": "maybe"}}}')
    with pytest.raises(InputError, match=r"'x\\ny' is not \"accept\" or \"reject\""):
        read_review(out / "review.json")


def test_the_report_lists_rejected_findings_apart(tmp_path: Path) -> None:
    c = crossing_findings(tmp_path)
    findings, hdmap = c.findings, c.hdmap
    write_report(tmp_path / "plain", findings, hdmap.frame, _info())
    ids = _ids(tmp_path / "plain")
    reviews = Reviews({ids["missing"]: Decision("reject", "<i>fine</i>", "bo", "missing"),
                       ids["moved"]: Decision("accept", finding="moved"),
                       ids["new"]: Decision("reject", finding="moved")})  # made on another kind: undecided
    out = tmp_path / "2026-12-02"
    tracks = {"<b>evil</b>.mcap": next(iter(c.extras().ego_tracks.values()))}  # a log name is drawn, escaped
    gpkg = dataclasses.replace(c.extras(), ego_tracks=tracks)
    write_report(out, findings, hdmap.frame, dataclasses.replace(_info(), reviews=reviews, hdmap=hdmap, gpkg=gpkg))
    props = {f["properties"]["finding_id"]: f["properties"] for f in
             json.loads((out / "changes.geojson").read_text())["features"]}
    assert props[ids["missing"]]["review"] == "rejected" and props[ids["moved"]]["review"] == "accepted"
    assert props[ids["new"]]["review"] is None
    page = (out / "report.html").read_text()
    findings_table = page[page.index('id="findings"'): page.index("Rejected by review")]
    rejected_table = page[page.index('id="rejected"'): page.index('<h2 id="review">')]
    assert f'data-finding-id="{ids["missing"]}"' in rejected_table
    assert f'data-finding-id="{ids["missing"]}"' not in findings_table
    assert f'data-finding-id="{ids["moved"]}"' in findings_table and "accepted" in findings_table
    data = page[page.index('id="review-data">'):]
    data = json.loads(data[len('id="review-data">'): data.index("</script>")])
    assert data["report"] == "2026-12-02" and set(data["decisions"]) == {ids["missing"], ids["moved"]}
    assert "<i>fine</i>" not in page and "\\u003ci\\u003efine" in page  # the note, escaped inside the script
    assert "<b>evil</b>" not in page and "ego track &lt;b&gt;evil&lt;/b&gt;.mcap" in page


# --- nights through `mapcheck validate` -----------------------------------------------------------------------

def _night_ns(day: str) -> int:
    return int(dt.datetime.fromisoformat(f"{day}T06:00:00+00:00").timestamp()) * 10**9


def _result(name: str, truth: list[np.ndarray], day: str, seed: int) -> LogResult:
    """A log's result as the pipeline would store it: the fixture drives' detections, stamped on ``day``."""
    frames = [dataclasses.replace(f, stamp_ns=f.stamp_ns + _night_ns(day)) for f in _frames(truth, seed=seed)]
    trace = np.array([[(f.stamp_ns - frames[0].stamp_ns) / 1e9, f.map_T_ego.x_m, f.map_T_ego.y_m] for f in frames])
    return LogResult(name, "0" * 64, frames, log_duration_s=float(trace[-1, 0]), ego_trace=trace)


@pytest.fixture(scope="module")
def nights(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """Night 1 on a stale map, a review, the fixed map it gives, then nights 2 and 3 on the fixed map."""
    import mapcheck.validate.run as run_mod

    d = tmp_path_factory.mktemp("nights")
    b = OsmBuilder()
    sid = crossing(b)
    stale = b.write(d / "map.osm")
    hd = load_map(stale, origin="49.0,8.4")
    lines = {k: hd.stop_lines[sid[f"stop{k}"]].xy_m for k in range(4)}
    truth = [lines[0], lines[1] + np.array([0.0, -2.0]), lines[3], np.array([[-30.0, -3.5], [-30.0, 0.0]])]
    days = ("2026-12-01", "2026-12-02", "2026-12-03")
    results = {f"n{k}.mcap": _result(f"n{k}.mcap", truth, day, seed=k) for k, day in enumerate(days, 1)}
    logs = {k: write_log(d / f"n{k}.mcap", n=5 + k) for k in (1, 2, 3)}  # real logs: their GNSS is screened
    reports = d / "reports"
    cfg = d / "c.toml"
    cfg.write_text('[map]\norigin = "49.0,8.4"\n')  # the frame the crafted detections are in

    def run(k: int, map_path: Path, out: Path, *extra: str) -> int:
        return main(["validate", str(logs[k]), "--map", str(map_path), "--out", str(out), "--store", str(d / "store"),
                     "--config", str(cfg), "--quiet", "--fail-on-change", *extra])

    rc: dict[str, int] = {}
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(run_mod, "process_serial", lambda todo, *a, **k: {lg: results[lg.name] for lg in todo})
        rc["night1"] = run(1, stale, reports / days[0])
        ids = _ids(reports / days[0])
        rc["review"] = main(["review", str(reports / days[0]), "--accept", ids["moved"], "--reject", ids["missing"],
                             "--note", "paint is there, worn", "--reviewer", "ana"])
        review = reports / days[0] / "review.json"
        rc["fixed"] = run(1, stale, d / "fixes" / days[0], "--write-fixed-map", "--review", str(review))
        fixed = d / "fixes" / days[0] / "fixed_map.osm"
        rc["night2"] = run(2, fixed, reports / days[1])
        rc["night3"] = run(3, fixed, reports / days[2])
        rc["rerun1"] = run(1, stale, reports / days[0])  # night 1 again: the reviewer's file stays and applies
    return {"dir": d, "reports": reports, "days": days, "rc": rc, "ids": ids, "sid": sid, "truth": truth,
            "review": review, "fixed": fixed}


def _summary(report: Path) -> dict[str, Any]:
    return dict(json.loads((report / "summary.json").read_text()))


@needs_model
def test_fixed_map_applies_accepted_and_undecided_findings_and_leaves_rejected_out(nights: dict[str, Any]) -> None:
    rc, ids, sid = nights["rc"], nights["ids"], nights["sid"]
    assert rc["night1"] == 3 and rc["review"] == 0
    assert rc["fixed"] == 3  # the accepted moved line and the undecided new one still count
    summary = _summary(nights["fixed"].parent)
    assert summary["review"]["source"] == str(nights["review"])
    assert summary["review"]["counts"] == {"accepted": 1, "rejected": 1, "undecided": 1}
    assert summary["review"]["rejected"] == [ids["missing"]] and summary["review"]["accepted"] == [ids["moved"]]
    fixed = load_map(nights["fixed"], origin="49.0,8.4")
    moved = nights["truth"][1]
    assert np.abs(fixed.stop_lines[sid["stop1"]].xy_m - moved).max() < 0.2  # accepted: applied
    assert fixed.stop_lines[sid["stop1"]].tags["mapcheck:finding"] == "moved"
    assert sid["stop2"] in fixed.stop_lines  # rejected "missing": the line stays
    added = [s for s in fixed.stop_lines.values() if s.tags.get("mapcheck:finding") == "new"]
    assert len(added) == 1  # undecided: applied, as without a review


@needs_model
def test_the_next_night_marks_the_rejected_finding_and_fail_on_change_ignores_it(nights: dict[str, Any]) -> None:
    rc, ids, reports, days = nights["rc"], nights["ids"], nights["reports"], nights["days"]
    assert rc["night2"] == 0  # only the rejected "missing" remains
    for day, source in ((days[1], str(reports / days[0] / "review.json")), (days[2], "history")):
        summary = _summary(reports / day)
        records = {r["key"]: r for r in summary["history"]["findings"]}
        rec = records[ids["missing"]]
        assert rec["review"] == "rejected" and rec["status"] == "persisting" and rec["first_seen"] == days[0]
        assert rec["review_detail"]["reviewer"] == "ana" and rec["review_detail"]["source"] == source
        assert records[ids["moved"]]["status"] == "resolved"  # the fixed map has it where it is now
        assert summary["review"]["rejected"] == [ids["missing"]] and summary["counts"]["missing"] == 1
        assert summary["review"]["counts"]["undecided"] == 0
        page = (reports / day / "report.html").read_text()
        rejected = page[page.index("Rejected by review"): page.index('<h2 id="review">')]
        assert f'data-finding-id="{ids["missing"]}"' in rejected
    assert rc["night3"] == 0  # the decision carried through night 2's history
    assert _summary(reports / days[1])["review"]["source"] == str(reports / days[0] / "review.json")
    assert _summary(reports / days[2])["review"]["files"] == []


@needs_model
def test_a_rerun_of_a_reviewed_night_keeps_its_review(nights: dict[str, Any]) -> None:
    first = nights["reports"] / nights["days"][0]
    assert nights["rc"]["rerun1"] == 3  # the accepted moved line and the undecided new one
    assert read_review(first / "review.json")[1][nights["ids"]["missing"]].decision == "reject"
    summary = _summary(first)
    assert summary["review"]["source"] == str(first / "review.json") and summary["review"]["rejected"] == [
        nights["ids"]["missing"]]
