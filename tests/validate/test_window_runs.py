"""``validate --window``: the earlier reports' logs join tonight's decision from the store, within the window."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest

from mapcheck.validate.evidence import StoreSink
from mapcheck.validate.inputs import LogInput
from mapcheck.validate.run import validate
from mapcheck.validate.store import EvidenceStore, store_key
from tests.validate.helpers import small_town

pytestmark = pytest.mark.slow
DAY_NS = 86_400 * 10**9


@pytest.fixture(scope="module")
def town(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Path]]:
    return small_town(tmp_path_factory.mktemp("window_town"), (30, 31))


def _summary(out: Path) -> dict:  # type: ignore[type-arg]
    return json.loads((out / "summary.json").read_text(encoding="utf-8"))  # type: ignore[no-any-return]


def test_earlier_nights_join_within_the_window(town: tuple[Path, list[Path]], tmp_path: Path) -> None:
    map_path, logs = town
    reports, store = tmp_path / "reports", tmp_path / "store"
    first = validate([LogInput((logs[0],))], map_path, reports / "2023-11-13", store=store, window_s=14 * 86400.0)
    assert "window" in _summary(first.out_dir)
    # an entry 20 nights older than tonight's logs, listed by a report before them
    sink = StoreSink(EvidenceStore(store))
    old = first.results[0]
    old = replace(old, sha256="0" * 64, log="old.mcap",
                  frames=[replace(f, stamp_ns=f.stamp_ns - 20 * DAY_NS, log="old.mcap") for f in old.frames])
    from mapcheck.config import Config
    from mapcheck.model.checkpoint import checkpoint_paths, default_checkpoint
    from mapcheck.validate.digest import checkpoint_sha256

    model_sha = checkpoint_sha256(*checkpoint_paths(default_checkpoint(None)))
    sink.save(store_key(old.sha256, model_sha, Config.default().evidence_digest()), old)
    (reports / "2023-10-24").mkdir()
    (reports / "2023-10-24" / "summary.json").write_text(json.dumps(
        {"inputs": {"logs": [{"name": "old.mcap", "sha256": old.sha256}]}}))

    tonight = [LogInput((logs[1],))]
    two = validate(tonight, map_path, reports / "2023-11-14", store=store, window_s=14 * 86400.0)
    win = _summary(two.out_dir)["window"]
    assert win["earlier_logs"] == [logs[0].name]
    assert win["left_out"] == {"outside the window": 1}
    assert two.processed == [logs[1].name]
    wide = validate(tonight, map_path, reports / "2023-11-15", store=store, window_s=30 * 86400.0)
    assert sorted(_summary(wide.out_dir)["window"]["earlier_logs"]) == sorted([logs[0].name, "old.mcap"])
    assert wide.processed == []
    # with --window 0 only tonight's logs decide, as without a window
    alone = validate(tonight, map_path, reports / "2023-11-16", store=store, window_s=0.0)
    assert "window" not in _summary(alone.out_dir)
    both = validate([LogInput((p,)) for p in logs], map_path, tmp_path / "r2" / "x", store=store, window_s=0.0)
    f_two = [(f.stop_line_id, f.finding, f.observations) for f in two.findings if f.stop_line_id is not None]
    f_both = [(f.stop_line_id, f.finding, f.observations) for f in both.findings if f.stop_line_id is not None]
    assert f_two == f_both  # the window's two nights hold the same evidence as both logs together
