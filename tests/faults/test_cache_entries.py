"""A stored entry whose result document is of the wrong shape is a miss, not an error on every rerun.

Also: a checkpoint whose JSON metadata does not fit its weights is a one-line ModelError naming the tensor.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mapcheck.changes.evidence import FrameDetections
from mapcheck.detect.segments import Segment
from mapcheck.geo import SE2
from mapcheck.validate.evidence import StoreSink
from mapcheck.validate.process import LogResult
from mapcheck.validate.store import EvidenceStore

KEY = "0123456789abcdef0123456789abcdef"
ISSUE = {"kind": "pose_gap", "severity": "warning", "message": "one issue", "topic": "/pose", "time": 1.5}


def _result(tmp_path: Path) -> LogResult:
    snap = tmp_path / "staging" / "1000.png"
    snap.parent.mkdir(parents=True)
    snap.write_bytes(b"\x89PNG")
    seg = Segment([1.0, 2.0], [3.0, 2.0], frame="map", score=0.9)
    frames = [
        FrameDetections("a.mcap", 1000, SE2(1.0, 2.0, 0.5), (seg,), ((4.0, 5.0, 0.1),), ((7.0, 1.0, 2.0, 0.5, 0.0),)),
        FrameDetections("a.mcap", 2000, SE2(2.0, 2.0, 0.5), ()),
    ]
    return LogResult("a.mcap", "f" * 64, frames, {1000: snap}, [dict(ISSUE)], {"inference": 0.1}, 12.5,
                     ego_trace=np.array([[0.0, 1.0, 2.0], [0.1, 2.0, 2.0]]))


def _saved(tmp_path: Path) -> StoreSink:
    sink = StoreSink(EvidenceStore(tmp_path / "store"))
    sink.save(KEY, _result(tmp_path))
    return sink


def test_a_saved_entry_loads_back(tmp_path: Path) -> None:
    hit = _saved(tmp_path).load(KEY)
    assert hit is not None and hit.cached and hit.issues == [ISSUE] and hit.log_duration_s == 12.5
    assert [f.stamp_ns for f in hit.frames] == [1000, 2000] and hit.frames[0].map_T_ego == SE2(1.0, 2.0, 0.5)
    assert hit.frames[0].detections[0].score == pytest.approx(0.9) and set(hit.snapshots) == {1000}
    assert hit.frames[0].stopped_xyh == ((4.0, 5.0, 0.1),) and hit.ego_trace.shape == (2, 3)


def _drop(key: str) -> Callable[[Any], Any]:
    def edit(doc: Any) -> Any:
        doc.pop(key)
        return doc

    return edit


def _frame(edit: Callable[[dict[str, Any]], Any]) -> Callable[[Any], Any]:
    def go(doc: Any) -> Any:
        edit(doc["frames"][0])
        return doc

    return go


def _set(key: str, value: Any) -> Callable[[Any], Any]:
    def edit(doc: Any) -> Any:
        doc[key] = value
        return doc

    return edit


EDITS: dict[str, Callable[[Any], Any]] = {
    "no issues": _drop("issues"),
    "no stages_s": _drop("stages_s"),
    "no log_duration_s": _drop("log_duration_s"),
    "no log": _drop("log"),
    "no sha256": _drop("sha256"),
    "no frames": _drop("frames"),
    "frame without pose": _frame(lambda f: f.pop("pose")),
    "frame without stamp": _frame(lambda f: f.pop("stamp_ns")),
    "frame without detections": _frame(lambda f: f.pop("detections")),
    "frame is a list": lambda d: {**d, "frames": [[1, 2, 3]]},
    "pose of two numbers": _frame(lambda f: f.update(pose=[1.0, 2.0])),
    "pose of strings": _frame(lambda f: f.update(pose=["a", "b", "c"])),
    "short detection": _frame(lambda f: f.update(detections=[[1.0, 2.0, 3.0]])),
    "detection of a number": _frame(lambda f: f.update(detections=[5])),
    "stopped of a number": _frame(lambda f: f.update(stopped=[1.0])),
    "stamp as text": _frame(lambda f: f.update(stamp_ns="soon")),
    "stamp as a list": _frame(lambda f: f.update(stamp_ns=[1])),
    "list top level": lambda d: [d],
    "string top level": lambda d: "result",
    "null top level": lambda d: None,
    "issues a number": _set("issues", 3),
    "issues a string": _set("issues", "broken"),
    "issues of numbers": _set("issues", [3]),
    "issues of lists": _set("issues", [["a"]]),
    "stages_s a list": _set("stages_s", [1, 2]),
    "stages_s of text": _set("stages_s", {"inference": "fast"}),
    "duration as text": _set("log_duration_s", "long"),
    "duration null": _set("log_duration_s", None),
    "log a number": _set("log", 7),
    "frames an object": _set("frames", {"0": {}}),
    "ego_trace of text": _set("ego_trace", [["a", "b", "c"]]),
    "ego_trace ragged": _set("ego_trace", [[1.0, 2.0]]),
}


@pytest.mark.parametrize("name", sorted(EDITS))
def test_a_wrongly_shaped_entry_is_a_miss(tmp_path: Path, name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    sink = _saved(tmp_path)
    got = sink.store.read(KEY)
    assert got is not None
    edited = EDITS[name](json.loads(json.dumps(got[0])))
    with monkeypatch.context() as m:  # the store hands back a document of the wrong shape
        m.setattr(sink.store, "read", lambda key: (edited, {}))
        assert sink.load(KEY) is None
    # the rerun overwrites the entry and then hits it
    sink.save(KEY, _result(tmp_path / "again"))
    assert sink.load(KEY) is not None


# ---- a checkpoint JSON that does not fit its weights (mapcheck/model/infer.py) --------------------------------------


def _mismatched_checkpoint(tmp_path: Path, edit: Callable[[dict[str, Any]], None]) -> tuple[Path, Path]:
    import torch

    from mapcheck.grid.spec import GridSpec
    from mapcheck.model.checkpoint import save_checkpoint
    from mapcheck.model.unet import build_model

    torch.manual_seed(0)
    spec = GridSpec(resolution_m=0.25, ahead_m=12.0, behind_m=4.0, side_m=8.0, multiple=16)
    w, j = save_checkpoint(tmp_path / "m", build_model(3, "tiny").eval(), channels=("intensity", "occupancy",
                           "valid_intensity"), spec=spec)
    meta = json.loads(j.read_text())
    edit(meta)
    j.write_text(json.dumps(meta))
    return w, j


def _wider(meta: dict[str, Any]) -> None:
    meta["model"]["base_width"] *= 2


def _more_channels(meta: dict[str, Any]) -> None:
    meta["channels"].append("elevation")
    meta["in_channels"] += 1


def _fewer_heads(meta: dict[str, Any]) -> None:
    meta["model"]["heads"] = ["seg"]


@pytest.mark.parametrize(
    ("edit", "needle"),
    [(_wider, "enc.0.0.weight"), (_more_channels, "enc.0.0.weight"), (_fewer_heads, "unexpected")],
)
def test_checkpoint_json_not_fitting_its_weights_is_one_line(
    tmp_path: Path, edit: Callable[[dict[str, Any]], None], needle: str
) -> None:
    from mapcheck.errors import ModelError
    from mapcheck.model.infer import Predictor

    w, j = _mismatched_checkpoint(tmp_path, edit)
    with pytest.raises(ModelError) as err:
        Predictor(w, threads=1)
    msg = str(err.value)
    assert "\n" not in msg and "\t" not in msg, msg
    assert needle in msg and str(w) in msg and j.name in msg and "delete" in msg
    assert "Error(s) in loading" not in msg
    j.unlink()  # what the hint says: the metadata embedded in the weights file fits them
    assert Predictor(w, threads=1).channels == ("intensity", "occupancy", "valid_intensity")
