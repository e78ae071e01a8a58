from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from mapcheck.changes import EvidenceAccumulator, decide
from mapcheck.grid.spec import GridSpec
from mapcheck.hdmap import load_map
from mapcheck.report import ReportInputs, write_report
from mapcheck.report import writer as writer_mod

from ..changes.test_decide import _frames
from ..hdmap.osm_fixtures import OsmBuilder, crossing


@pytest.fixture()
def findings_and_map(tmp_path: Path):  # type: ignore[no-untyped-def]
    b = OsmBuilder()
    ids = crossing(b)
    hdmap = load_map(b.write(tmp_path / "m.osm"), origin="49.0,8.4")
    lines = {k: hdmap.stop_lines[ids[f"stop{k}"]].xy_m for k in range(4)}
    truth = [lines[0], lines[1] + np.array([0.0, -2.0]), lines[3], np.array([[-30.0, -3.5], [-30.0, 0.0]])]
    acc = EvidenceAccumulator(hdmap, GridSpec())
    frames = _frames(truth, seed=1)
    frames = [
        type(f)("<b>evil</b>.mcap" if f.log == "log0" else f.log, f.stamp_ns, f.map_T_ego, f.detections) for f in frames
    ]
    acc.add_frames(frames)
    return decide(acc), hdmap


def _info() -> ReportInputs:
    return ReportInputs(
        inputs={"map": {"path": "m.osm", "sha256": "0" * 64}, "logs": [{"path": "<b>evil</b>.mcap", "sha256": "1"}]},
        model={"name": "test", "sha256": "2"},
        config_hash="abc",
        snapshots={"1011": b"\x89PNG\r\n\x1a\n"},
    )


def test_report_files_and_schema(findings_and_map, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    findings, hdmap = findings_and_map
    out = tmp_path / "rep"
    summary = write_report(out, findings, hdmap.frame, _info())
    assert {p.name for p in out.iterdir()} == {"summary.json", "changes.geojson", "intersections", "report.html"}
    doc = json.loads((out / "summary.json").read_text())
    assert doc == summary
    assert set(doc["counts"]) == {"confirmed", "moved", "missing", "new", "unobserved"}
    assert doc["counts"]["moved"] == 1 and doc["counts"]["missing"] == 1 and doc["counts"]["new"] == 1
    codes = {i["issue_code"] for i in doc["issues"]}
    assert {"stop_line.moved", "stop_line.missing", "stop_line.new"} <= codes
    for issue in doc["issues"]:
        assert set(issue) >= {"issue_code", "severity", "primitive", "id", "message"}
    fc = json.loads((out / "changes.geojson").read_text())
    assert fc["type"] == "FeatureCollection" and len(fc["features"]) == len(findings)
    lo = hdmap.frame.to_wgs84(np.array([hdmap.bounds_m[:2]]))[0] - 1e-3
    hi = hdmap.frame.to_wgs84(np.array([hdmap.bounds_m[2:]]))[0] + 1e-3
    required = {
        "finding",
        "stop_line_id",
        "intersection_id",
        "offset_m",
        "angle_deg",
        "observations",
        "detections",
        "match_rate",
        "confidence",
        "logs",
        "first_seen",
        "last_seen",
    }
    for feat in fc["features"]:
        assert feat["type"] == "Feature" and required <= set(feat["properties"])
        g = feat["geometry"]
        lines = g["coordinates"] if g["type"] == "MultiLineString" else [g["coordinates"]]
        for line in lines:
            c = np.array(line)
            assert c.shape[1] == 2 and np.all(c >= lo) and np.all(c <= hi)
    moved = next(f for f in fc["features"] if f["properties"]["finding"] == "moved")
    assert moved["geometry"]["type"] == "MultiLineString" and moved["properties"]["geometry_roles"] == [
        "observed",
        "map",
    ]
    inter = sorted(p.name for p in (out / "intersections").iterdir())
    assert inter == sorted(f"{i}.geojson" for i in {f.intersection_id for f in findings})


def test_html_escapes_values_from_logs(findings_and_map, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    findings, hdmap = findings_and_map
    out = tmp_path / "rep"
    write_report(out, findings, hdmap.frame, _info())
    page = (out / "report.html").read_text()
    assert "<b>evil</b>" not in page and "&lt;b&gt;evil&lt;/b&gt;" in page
    # self-contained: nothing is fetched (the only links are to the reviewer's own JOSM, on 127.0.0.1)
    assert "http://" not in page.replace('xmlns="http://www.w3.org/2000/svg"', "").replace(
        "http://127.0.0.1:8111/load_and_zoom", "")


def test_interrupted_write_keeps_previous_report(findings_and_map, tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    findings, hdmap = findings_and_map
    out = tmp_path / "rep"
    write_report(out, findings, hdmap.frame, _info())
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}

    def boom(*a: object, **k: object) -> str:
        raise KeyboardInterrupt

    monkeypatch.setattr(writer_mod, "render_html", boom)
    with pytest.raises(KeyboardInterrupt):
        write_report(out, findings[:1], hdmap.frame, _info())
    after = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    assert after == before
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def _chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        if shutil.which(name):
            return shutil.which(name)
    return None


@pytest.mark.slow
def test_report_opens_in_headless_chromium(findings_and_map, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    exe = _chromium()
    if exe is None:
        pytest.skip("no chromium on this machine (.ci/run installs Debian's chromium package)")
    findings, hdmap = findings_and_map
    out = tmp_path / "rep"
    write_report(out, findings, hdmap.frame, _info())
    profile = tmp_path / "profile"
    cmd = [
        exe,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        f"--user-data-dir={profile}",
        "--enable-logging=stderr",
        "--v=0",
        "--dump-dom",
        (out / "report.html").as_uri(),
    ]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    dom = res.stdout
    assert 'id="findings"' in dom and "moved" in dom and "missing" in dom
    console_errors = [ln for ln in res.stderr.splitlines() if "CONSOLE" in ln and ("Error" in ln or "error" in ln)]
    assert console_errors == []
