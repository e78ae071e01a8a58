"""End to end, in-process: simulate a tiny town, a stale map and a drive; validate with the shipped model."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from mapcheck.cli import main
from mapcheck.model.checkpoint import DEFAULT_CHECKPOINT, checkpoint_paths

pytestmark = pytest.mark.slow

if not checkpoint_paths(DEFAULT_CHECKPOINT)[0].is_file():
    pytest.skip("the default checkpoint is not installed (tools/train_default.sh trains it)", allow_module_level=True)


@pytest.fixture(scope="module")
def town(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    from mapcheck.sim.drive import DriveConfig, simulate_drive
    from mapcheck.sim.stale import make_stale_map
    from mapcheck.sim.synth import simulate_world

    d = tmp_path_factory.mktemp("e2e")
    simulate_world(d / "world", 5, "grid", 240.0, (49.0, 8.4))
    make_stale_map(d / "world" / "map.osm", d / "stale" / "map.osm", d / "truth.json", 5, moved=1, deleted=1, added=1)
    simulate_drive(d / "world", d / "drive.mcap", DriveConfig(duration_s=30.0, seed=3, passes=2))
    return {
        "dir": d,
        "world": d / "world",
        "stale": d / "stale" / "map.osm",
        "log": d / "drive.mcap",
        "truth": d / "truth.json",
    }


def test_validate_writes_a_complete_deterministic_report(
    town: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    d = town["dir"]
    args = ["validate", str(town["log"]), "--map", str(town["stale"]), "--cache", str(d / "cache"), "--quiet"]
    assert main([*args, "--out", str(d / "r1")]) == 0
    out = capsys.readouterr().out
    assert "report:" in out
    summary = json.loads((d / "r1" / "summary.json").read_text())
    assert set(summary["counts"]) == {"confirmed", "moved", "missing", "new", "unobserved"}
    assert json.loads((d / "r1" / "timing.json").read_text())["logs"][0]["cached"] is False
    assert len(summary["inputs"]["map"]["sha256"]) == 64
    fc = json.loads((d / "r1" / "changes.geojson").read_text())
    coords = np.array(
        [
            c
            for f in fc["features"]
            for line in (
                f["geometry"]["coordinates"]
                if f["geometry"]["type"] == "MultiLineString"
                else [f["geometry"]["coordinates"]]
            )
            for c in line
        ]
    )
    assert np.all(np.abs(coords[:, 0] - 8.4) < 0.01) and np.all(np.abs(coords[:, 1] - 49.0) < 0.01)
    # A rerun is served from the cache and gives the same report.
    assert main([*args, "--out", str(d / "r2")]) == 0
    again = json.loads((d / "r2" / "summary.json").read_text())
    assert json.loads((d / "r2" / "timing.json").read_text())["logs"][0]["cached"] is True
    for name in ("changes.geojson",):
        assert (d / "r1" / name).read_bytes() == (d / "r2" / name).read_bytes()
    assert again["counts"] == summary["counts"] and again["issues"] == summary["issues"]


def test_store_reuses_evidence_across_maps_and_decision_settings(town: dict[str, Path], tmp_path: Path) -> None:
    d = town["dir"]
    cfg = tmp_path / "c.toml"
    cfg.write_text("[validate]\nmoved_threshold_m = 0.6\n")
    base = ["validate", str(town["log"]), "--store", str(d / "cache"), "--quiet"]

    def cached(name: str) -> bool:
        return bool(json.loads((tmp_path / name / "timing.json").read_text())["logs"][0]["cached"])

    assert main([*base, "--map", str(town["stale"]), "--out", str(tmp_path / "s")]) == 0
    # evidence does not depend on the map or on decision-only settings: another map or threshold reuses it
    assert main([*base, "--map", str(town["stale"]), "--config", str(cfg), "--out", str(tmp_path / "a")]) == 0
    assert cached("a")
    assert main([*base, "--map", str(town["world"] / "map.osm"), "--out", str(tmp_path / "b")]) == 0
    assert cached("b")
    stale = json.loads((tmp_path / "s" / "summary.json").read_text())["counts"]
    true = json.loads((tmp_path / "b" / "summary.json").read_text())["counts"]
    assert stale != true  # decided against the map given, from the same evidence
    # a setting the per-log work reads is another key: processed again
    per_log = tmp_path / "p.toml"
    per_log.write_text("[lines]\nmin_length_m = 1.2\n")
    assert main([*base, "--map", str(town["stale"]), "--config", str(per_log), "--out", str(tmp_path / "p")]) == 0
    assert not cached("p")
    # the same weights with another threshold in the checkpoint's metadata are another model
    weights, sidecar = checkpoint_paths(DEFAULT_CHECKPOINT)
    ck = tmp_path / "ck" / "m.safetensors"
    ck.parent.mkdir()
    shutil.copyfile(weights, ck)
    meta = json.loads(sidecar.read_text())
    same = ["--map", str(town["stale"]), "--config", str(cfg), "--model", str(ck)]
    for k, threshold in enumerate((meta["inference"]["threshold"], 0.55)):
        meta["inference"]["threshold"] = threshold
        ck.with_suffix(".json").write_text(json.dumps(meta))
        assert main([*base, *same, "--out", str(tmp_path / f"m{k}")]) == 0
        cached = json.loads((tmp_path / f"m{k}" / "timing.json").read_text())["logs"][0]["cached"]
        assert cached is False


def test_shipped_model_finds_stop_lines_near_the_ego(
    town: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "eval.json"
    assert main(["evaluate", str(town["log"]), "--map", str(town["world"] / "map.osm"), "--json", str(out)]) == 0
    assert "Precision" in capsys.readouterr().out or out.is_file()
    bins = json.loads(out.read_text())["bins"][:3]  # 0-30 m
    n_gt = sum(b["n_gt"] for b in bins)
    tp = sum(round((b["recall"] or 0.0) * b["n_gt"]) for b in bins)
    n_pred = sum(b["n_pred"] for b in bins)
    assert n_gt > 0
    # regression tolerance for the shipped model (it measured recall 0.55, precision 0.97 at 0-30 m here)
    assert tp / n_gt >= 0.3
    assert n_pred > 0 and tp / n_pred >= 0.6


def test_fixed_map_and_fail_on_change(town: dict[str, Path], tmp_path: Path) -> None:
    d = town["dir"]
    rc = main(
        [
            "validate",
            str(town["log"]),
            "--map",
            str(town["stale"]),
            "--cache",
            str(d / "cache"),
            "--quiet",
            "--out",
            str(tmp_path / "r"),
            "--write-fixed-map",
            "--fail-on-change",
        ]
    )
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    changed = sum(summary["counts"][k] for k in ("moved", "missing", "new"))
    assert rc == (3 if changed else 0)
    assert (tmp_path / "r" / "fixed_map.osm").is_file()


def test_parallel_workers_give_the_same_report(town: dict[str, Path], tmp_path: Path) -> None:
    import shutil

    second = tmp_path / "drive_copy.mcap"
    shutil.copyfile(town["log"], second)
    base = ["validate", str(town["log"]), str(second), "--map", str(town["stale"]), "--quiet"]
    assert main([*base, "--out", str(tmp_path / "one"), "--cache", str(tmp_path / "c1")]) == 0
    assert main([*base, "--out", str(tmp_path / "two"), "--cache", str(tmp_path / "c2"), "--workers", "2"]) == 0
    assert (tmp_path / "one" / "changes.geojson").read_bytes() == (tmp_path / "two" / "changes.geojson").read_bytes()
    assert not list((tmp_path / "c2").glob(".*staging"))


def test_a_second_night_reports_what_changed_since_the_first(town: dict[str, Path], tmp_path: Path) -> None:
    base = ["validate", str(town["log"]), "--store", str(town["dir"] / "cache"), "--quiet"]
    assert main([*base, "--map", str(town["stale"]), "--out", str(tmp_path / "reports" / "2026-12-01")]) in (0, 3)
    first = json.loads((tmp_path / "reports" / "2026-12-01" / "summary.json").read_text())["history"]
    changes = [r for r in first["findings"] if r["status"] == "new"]
    assert changes and first["previous_report"] is None
    # the next night, against the true map: the stale map's changes are resolved
    assert main([*base, "--map", str(town["world"] / "map.osm"), "--out", str(tmp_path / "reports" / "2026-12-02")]) \
        in (0, 3)
    second = json.loads((tmp_path / "reports" / "2026-12-02" / "summary.json").read_text())["history"]
    assert second["previous_report"] == "2026-12-01"
    statuses = {r["key"]: r["status"] for r in second["findings"]}
    assert any(statuses[r["key"]] == "resolved" for r in changes if r["key"].startswith("line:"))
    html = (tmp_path / "reports" / "2026-12-02" / "report.html").read_text()
    assert html.index("Since last night") < html.index("<h2>Findings</h2>")
