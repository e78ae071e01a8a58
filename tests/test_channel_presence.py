"""Every report says which sensor channels each log supplied (lidar, camera ground layers, traffic)."""

from __future__ import annotations

import html
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest

from mapcheck.cli import main
from mapcheck.config import Config
from mapcheck.grid.spec import GridSpec
from mapcheck.logs.msgs import SIM_TOPICS
from mapcheck.logs.writer import LogWriter
from mapcheck.model.checkpoint import DEFAULT_CHECKPOINT, checkpoint_paths
from mapcheck.report.channels import channel_presence, channels_line, echo_missing_channels, missing_channel_lines
from mapcheck.validate.evidence import StoreSink
from mapcheck.validate.inputs import LogInput
from mapcheck.validate.process import LogResult, process_log
from mapcheck.validate.resultdoc import parse_result, result_doc
from mapcheck.validate.store import EvidenceStore
from tests.faults.test_map_overlap import _map
from tests.logs.helpers import write_log

needs_model = pytest.mark.skipif(not checkpoint_paths(DEFAULT_CHECKPOINT)[0].is_file(),
                                 reason="the default checkpoint is not installed")
ALL = {"frames": 30, "lidar": 30, "camera": 30, "markings": 30, "semantics": 30, "tracks": 30, "derived_tracks": 0}
NO_CAMERA = {**ALL, "camera": 0, "markings": 0, "semantics": 0}
CAMERA_LINE = "camera: none, markings and semantics empty; expect lower recall beyond 20 m"
STRIPPED = "no-cam&<x>.mcap"


def _without_ground(path: Path, n: int = 30) -> Path:
    """The helpers' simulated log without the /perception/ground/* topics (tracks, GNSS and the rest kept)."""
    topics = {k: v for k, v in SIM_TOPICS.items() if k not in ("markings", "semantics")}
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(LogWriter, "write_ground", lambda self, layer: None)
        return write_log(path, n=n, topics=topics)


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("channels")
    return {"map": _map(d / "map.osm"), "all": write_log(d / "all.mcap", n=30),
            "stripped": _without_ground(d / STRIPPED)}


# ---- the lines --------------------------------------------------------------------------------------------------
def test_all_present_has_no_missing_line() -> None:
    doc = channel_presence(ALL)
    assert doc is not None and doc["missing"] == []
    assert doc["lidar"] == {"frames": 30, "supplied": True}
    assert doc["camera"] == {"frames": 30, "supplied": True, "markings": 30, "semantics": 30}
    assert doc["traffic"] == {"frames": 30, "supplied": True, "derived_frames": 0}
    assert channels_line(doc) == "lidar 30/30, camera 30/30 (markings 30, semantics 30), traffic 30/30"


def test_missing_groups_get_plain_lines() -> None:
    doc = channel_presence(NO_CAMERA)
    assert doc is not None and doc["camera"]["supplied"] is False
    assert doc["missing"] == [{"group": "camera", "message": CAMERA_LINE}]
    traffic = channel_presence({**ALL, "tracks": 0, "derived_tracks": 30})
    assert traffic is not None and traffic["missing"] == [{"group": "traffic", "message": (
        "traffic: none in the log, traffic channels from lidar-derived tracks; expect little change in recall")}]
    no_marks = channel_presence({**ALL, "markings": 0})
    assert no_marks is not None and no_marks["missing"][0]["message"].startswith("camera: no markings layer")
    assert channel_presence(dict.fromkeys(ALL, 0))["missing"] == []  # type: ignore[index]  # no frame: skipped
    assert channel_presence(None) is None and "not recorded" in channels_line(None)


def test_lines_quote_the_checkpoints_measured_rates() -> None:
    bins = [{"range_m": [lo, lo + 10], "recall": r} for lo, r in zip(range(0, 50, 10), (0.9, 0.95, 0.9, 0.8, 0.6),
                                                                      strict=True)]
    doc = channel_presence(NO_CAMERA, {"metrics": {"range_bins": bins}})
    assert doc is not None and doc["missing"][0]["message"] == (
        CAMERA_LINE + " than the checkpoint's measured 0.90 at 20-30 m, 0.80 at 30-40 m, 0.60 at 40-50 m")
    without = [{**b, "recall": b["recall"] / 2} for b in bins[:2]]
    doc = channel_presence(NO_CAMERA, {"metrics": {"range_bins": bins, "without": {"camera": without}}})
    assert doc is not None and doc["missing"][0]["message"] == (
        "camera: none, markings and semantics empty; the checkpoint's measured recall without camera: "
        "0.45 at 0-10 m (0.90 with it), 0.47 at 10-20 m (0.95 with it)")


def test_evaluate_lines() -> None:
    per_log = [{"log": "a.mcap", "channels": channel_presence(ALL)},
               {"log": "b.mcap", "channels": channel_presence(NO_CAMERA)}, {"log": "c.mcap", "channels": None}]
    assert missing_channel_lines(per_log) == [f"b.mcap: {CAMERA_LINE}"]
    seen: list[str] = []
    echo_missing_channels(per_log, seen.append)
    assert seen == [f"b.mcap: {CAMERA_LINE}"]


# ---- the counts: replay -> fusion -> result -> store ------------------------------------------------------------
class _Meta:
    path = Path("fake.safetensors")
    meta: dict[str, object] = {"inference": {"threshold": 0.5}}


class _Blank:
    """A predictor that finds nothing (the counts come from fusion, not from the network)."""

    spec = GridSpec()
    batch_size = 4
    threshold = 0.5
    checkpoint = _Meta()

    def predict(self, grids: np.ndarray, channels: Sequence[str] | None = None) -> np.ndarray:
        return np.zeros((grids.shape[0], *grids.shape[2:]), np.float32)


def test_replay_counts_the_inputs_and_the_store_keeps_them(logs: dict[str, Path], tmp_path: Path) -> None:
    cfg = Config.default()
    full = process_log(LogInput((logs["all"],)), _Blank(), cfg, tmp_path / "a")
    stripped = process_log(LogInput((logs["stripped"],)), _Blank(), cfg, tmp_path / "b")
    assert full.channels is not None and stripped.channels is not None
    n = full.channels["frames"]
    assert n > 20 and all(full.channels[k] == n for k in ("lidar", "camera", "markings", "semantics", "tracks"))
    assert stripped.channels["frames"] == n and stripped.channels["camera"] == 0 and stripped.channels["tracks"] == n
    assert channel_presence(full.channels)["missing"] == []  # type: ignore[index]
    assert [m["group"] for m in channel_presence(stripped.channels)["missing"]] == ["camera"]  # type: ignore[index]
    sink = StoreSink(EvidenceStore(tmp_path / "store"))
    sink.save("k1", stripped)
    back = sink.load("k1")
    assert back is not None and back.cached and back.channels == stripped.channels
    old = result_doc(LogResult("a.mcap", "0" * 64, []))
    del old["channels"]  # evidence stored before channels were recorded
    assert parse_result(old, {}).channels is None
    with pytest.raises(ValueError):
        parse_result({**old, "channels": {"frames": "many"}}, {})


# ---- the reports ------------------------------------------------------------------------------------------------
def _validate(out: Path, store: Path, paths: list[Path], map_path: Path) -> int:
    return main(["validate", *map(str, paths), "--map", str(map_path), "--out", str(out), "--store", str(store),
                 "--quiet"])


@needs_model
def test_reports_say_which_channels_each_log_supplied(
    logs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    paths = [logs["all"], logs["stripped"]]
    assert _validate(tmp_path / "r1", tmp_path / "store", paths, logs["map"]) == 0
    out = capsys.readouterr().out
    summary = json.loads((tmp_path / "r1" / "summary.json").read_text())
    entries = {e["name"]: e for e in summary["inputs"]["logs"]}
    full, bare = entries["all.mcap"]["channels"], entries[STRIPPED]["channels"]
    assert full["missing"] == [] and full["camera"]["supplied"] and full["traffic"]["supplied"]
    assert full["lidar"]["frames"] == full["frames"] > 0
    assert bare["camera"] == {"frames": 0, "supplied": False, "markings": 0, "semantics": 0}
    assert bare["lidar"]["supplied"] and bare["traffic"]["supplied"]
    assert [m["group"] for m in bare["missing"]] == ["camera"]
    assert bare["missing"][0]["message"].startswith(CAMERA_LINE)
    issues = [i for i in summary["issues"] if i.get("kind") == "channel_missing"]
    assert [(i["log"], i["group"], i["issue_code"]) for i in issues] == [(STRIPPED, "camera", "log.channel_missing")]
    assert any(ln.startswith(f"{STRIPPED}: ") and "channel_missing: camera: none" in ln for ln in out.splitlines())
    page = (tmp_path / "r1" / "report.html").read_text()
    assert "<h2>Channels</h2>" in page and STRIPPED not in page
    assert f"Channels of <b>{html.escape(STRIPPED)}</b>: " in page and html.escape(CAMERA_LINE) in page
    assert "Channels of <b>all.mcap</b>: lidar " in page
    # a rerun served from the store does no per-log work and reports the same channels
    assert _validate(tmp_path / "r2", tmp_path / "store", paths, logs["map"]) == 0
    again = json.loads((tmp_path / "r2" / "summary.json").read_text())
    assert all(e["cached"] for e in json.loads((tmp_path / "r2" / "timing.json").read_text())["logs"])
    assert [e["channels"] for e in again["inputs"]["logs"]] == [e["channels"] for e in summary["inputs"]["logs"]]
    assert again["issues"] == summary["issues"]
    assert (tmp_path / "r2" / "report.html").read_text().count("Channels of") == 2


def test_evaluate_says_which_channels_each_log_supplied(logs: dict[str, Path]) -> None:
    from mapcheck.evaluation.logs import evaluate_logs
    from mapcheck.hdmap import load_map

    cfg = Config.default()
    hd = load_map(logs["map"], cfg)
    _total, per_log = evaluate_logs([(LogInput((logs["all"],)), hd), (LogInput((logs["stripped"],)), hd)],
                                    _Blank(), cfg)
    assert [e["channels"]["camera"]["supplied"] for e in per_log] == [True, False]
    json.dumps(per_log)  # the evaluate JSON holds it as is
    assert missing_channel_lines(per_log) == [f"{STRIPPED}: {CAMERA_LINE}"]
