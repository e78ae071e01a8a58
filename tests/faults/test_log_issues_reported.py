"""Fault: damaged, empty and unreadable logs are reported (console, summary.json, report.html), not passed silently.

Also the exit codes of a run with skipped logs (4), with changes and ``--fail-on-change`` (3 wins over 4), and
results cached before issues were structured.
"""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from mapcheck.cli import main
from mapcheck.model.checkpoint import DEFAULT_CHECKPOINT, checkpoint_paths
from mapcheck.validate.evidence import StoreSink
from mapcheck.validate.process import LogResult
from mapcheck.validate.resultdoc import result_doc
from mapcheck.validate.store import EvidenceStore
from tests.faults.test_map_overlap import _map, _validate
from tests.logs.helpers import write_log

needs_model = pytest.mark.skipif(not checkpoint_paths(DEFAULT_CHECKPOINT)[0].is_file(),
                                 reason="the default checkpoint is not installed")
ISSUE_KEYS = {"kind", "severity", "message", "topic", "time"}


def _cut(src: Path, dst: Path, frac: float) -> Path:
    data = src.read_bytes()
    dst.write_bytes(data[: int(len(data) * frac)])
    return dst


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("damaged")
    whole = write_log(d / "whole.mcap", n=60)  # 6 s at 10 Hz
    junk = d / "junk.mcap"
    junk.write_bytes(b"this is not a drive log " * 64)
    junk2 = d / "junk2.mcap"
    junk2.write_bytes(b"\x00" * 4096)
    return {
        "dir": d,
        "map": _map(d / "map.osm"),
        "whole": whole,
        "cut": _cut(whole, d / "cut&<x>.mcap", 0.6),  # 3.7 s left: 3 inference frames
        "stub": _cut(whole, d / "stub.mcap", 0.1),  # 0.5 s left: no inference frame (1 Hz)
        "junk": junk,
        "junk2": junk2,
    }


@needs_model
def test_a_truncated_log_is_reported_everywhere(
    logs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert _validate(tmp_path, [logs["cut"]], logs["map"]) == 0
    out = capsys.readouterr().out
    text = (tmp_path / "out" / "summary.json").read_text()
    assert "ReplayIssue(" not in text
    summary = json.loads(text)
    mine = [i for i in summary["issues"] if i.get("log") == "cut&<x>.mcap"]
    assert mine and mine[0]["kind"] == "log_truncated" and mine[0]["primitive"] == "log"
    assert "cut" in mine[0]["message"] and isinstance(mine[0]["time"], float)
    per_log = summary["inputs"]["logs"][0]["issues"]
    assert per_log and set(per_log[0]) >= ISSUE_KEYS and per_log[0]["kind"] == "log_truncated"
    assert summary["skipped_logs"] == []
    html = (tmp_path / "out" / "report.html").read_text()
    assert "Log issues" in html and "log_truncated" in html
    assert "cut&amp;&lt;x&gt;.mcap" in html and "cut&<x>" not in html
    line = next(ln for ln in out.splitlines() if ln.startswith("cut&<x>.mcap: "))
    assert "1 error (log_truncated: " in line
    assert out.index("confirmed:") < out.index(line)
    # served from the cache the second time: the same structured issues
    assert _validate(tmp_path, [logs["cut"]], logs["map"]) == 0
    again = json.loads((tmp_path / "out" / "summary.json").read_text())
    timing = json.loads((tmp_path / "out" / "timing.json").read_text())
    assert timing["logs"][0]["cached"] is True and again["issues"] == summary["issues"]


@needs_model
def test_a_log_without_inference_frames_is_skipped(
    logs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert _validate(tmp_path, [logs["stub"]], logs["map"]) == 4
    out = capsys.readouterr().out
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert [(s["log"], s["kind"]) for s in summary["skipped_logs"]] == [("stub.mcap", "no_inference_frame")]
    kinds = {i["kind"] for i in summary["issues"] if i.get("log") == "stub.mcap"}
    assert kinds >= {"no_inference_frame", "log_truncated"}
    assert "stub.mcap: skipped" in out


@needs_model
def test_one_unreadable_log_does_not_end_the_night(
    logs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert _validate(tmp_path, [logs["junk"], logs["whole"]], logs["map"]) == 4
    out = capsys.readouterr().out
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    skipped = {s["log"]: s for s in summary["skipped_logs"]}
    assert set(skipped) == {"junk.mcap"} and skipped["junk.mcap"]["kind"] == "log_unreadable"
    assert "not a ROS 1 bag" in skipped["junk.mcap"]["reason"]
    entries = {e["name"]: e for e in summary["inputs"]["logs"]}
    assert entries["whole.mcap"]["frames"] > 0 and entries["junk.mcap"]["frames"] == 0
    assert any(i.get("log") == "junk.mcap" and i["kind"] == "log_unreadable" for i in summary["issues"])
    html = (tmp_path / "out" / "report.html").read_text()
    assert "junk.mcap" in html and "not a ROS 1 bag" in html
    line = next(ln for ln in out.splitlines() if ln.startswith("junk.mcap: "))
    assert "skipped" in line and "not a ROS 1 bag" in line


@needs_model
def test_every_log_unreadable_is_one_input_error(
    logs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert _validate(tmp_path, [logs["junk"], logs["junk2"]], logs["map"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "junk.mcap" in err and "junk2.mcap" in err
    assert not (tmp_path / "out").exists()


def test_stored_entries_with_string_issues_still_load(tmp_path: Path) -> None:
    res = LogResult("a.mcap", "0" * 64, [], issues=[{"kind": "sweep_gap", "severity": "warning", "message": "gap",
                                                     "topic": "/points", "time": 12.5}])
    sink = StoreSink(EvidenceStore(tmp_path))
    sink.save("k0", res)
    assert sink.load("k0").issues == res.issues  # type: ignore[union-attr]
    doc = result_doc(res)
    doc["issues"] = ["ReplayIssue(kind='sweep_gap', severity='warning', message='gap')"]
    sink.store.write("k0", doc, {})
    old = sink.load("k0")
    assert old is not None and old.issues == [{"kind": "unknown", "severity": "warning", "message": doc["issues"][0],
                                               "topic": None, "time": None}]


def _fake_result(tmp_path: Path, finding: str, skipped: bool) -> Any:
    f = SimpleNamespace(finding=finding, stop_line_id=7, intersection_id="int-7", offset_m=0.0, angle_deg=0.0,
                        observations=3, detections=3, confidence=0.9)
    skipped_logs = [{"log": "b.mcap", "kind": "log_unreadable", "reason": "b.mcap is not a log"}] if skipped else []
    issues = [{"issue_code": "log.log_unreadable", "severity": "Error", "primitive": "log", "id": None,
               "log": "b.mcap", "kind": "log_unreadable", "message": "b.mcap is not a log", "topic": None,
               "time": None}] if skipped else []
    summary = {"skipped_logs": skipped_logs, "issues": issues, "inputs": {"logs": []}}
    return SimpleNamespace(out_dir=tmp_path, findings=[f], summary=summary, results=[], hdmap=None)


@pytest.mark.parametrize(("finding", "skipped", "fail_on_change", "rc"), [
    ("confirmed", False, True, 0),
    ("new", False, False, 0),
    ("new", False, True, 3),
    ("confirmed", True, True, 4),
    ("new", True, False, 4),
    ("new", True, True, 3),  # 3 wins over 4
])
def test_exit_codes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, finding: str, skipped: bool,
                    fail_on_change: bool, rc: int) -> None:
    import mapcheck.validate.run as run_mod

    monkeypatch.setattr(run_mod, "validate", lambda *a, **k: _fake_result(tmp_path, finding, skipped))
    log = tmp_path / "a.mcap"
    log.write_bytes(b"x")
    args = ["validate", str(log), "--map", str(tmp_path / "m.osm"), "--out", str(tmp_path / "o"), "--quiet"]
    assert main([*args, *(["--fail-on-change"] if fail_on_change else [])]) == rc
