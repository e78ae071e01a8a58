"""Fault 4 (c, d): checkpoints with non-finite weights or bad metadata are refused with a one-line ModelError."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
import torch

from mapcheck.errors import ModelError
from mapcheck.grid.spec import GridSpec
from mapcheck.model import checkpoint as ckmod
from mapcheck.model.checkpoint import load_checkpoint, save_checkpoint
from mapcheck.model.unet import build_model

CH = ("intensity", "occupancy", "valid_intensity")
SPEC = GridSpec(resolution_m=0.25, ahead_m=12.0, behind_m=4.0, side_m=8.0, multiple=16)


def _saved(tmp_path: Path, poison: float | None = None) -> tuple[Path, str]:
    torch.manual_seed(0)
    model = build_model(3, "tiny").eval()
    name = next(n for n, p in model.named_parameters() if p.ndim == 4)
    if poison is not None:
        with torch.no_grad():
            dict(model.named_parameters())[name].view(-1)[3] = poison
    w, _ = save_checkpoint(tmp_path / "m", model, channels=CH, spec=SPEC)
    return w, name


def _one_line(err: pytest.ExceptionInfo[ModelError]) -> str:
    msg = str(err.value)
    assert "\n" not in msg, msg
    return msg


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_non_finite_weights_are_refused(tmp_path: Path, bad: float) -> None:
    w, tensor = _saved(tmp_path, bad)
    with pytest.raises(ModelError) as err:
        load_checkpoint(w)
    msg = _one_line(err)
    assert tensor in msg and str(w) in msg and "NaN or infinite" in msg


def _edit_meta(tmp_path: Path, edit: Any) -> Path:
    w, _ = _saved(tmp_path)
    j = w.with_suffix(".json")
    meta = json.loads(j.read_text())
    edit(meta)
    j.write_text(json.dumps(meta))
    return w


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        (lambda m: m.pop("grid"), "lacks 'grid'"),
        (lambda m: m.pop("channels"), "lacks 'channels'"),
        (lambda m: m.update(in_channels="ten"), "'in_channels' is str"),
        (lambda m: m.update(in_channels=4), "4 in_channels"),
        (lambda m: m.update(grid="big"), "'grid' is str"),
        (lambda m: m["grid"].update(resolution_m="fine"), "'resolution_m' is str"),
        (lambda m: m["grid"].update(side_m=-3.0), "side_m"),
        (lambda m: m["grid"].update(multiple=0), "multiple"),
        (lambda m: m["model"].update(depth="deep"), "model or targets are invalid"),
        (lambda m: m.update(targets={"d_thresh": -1}), "model or targets are invalid"),
    ],
)
def test_bad_metadata_is_a_one_line_model_error(tmp_path: Path, edit: Any, needle: str) -> None:
    w = _edit_meta(tmp_path, edit)
    with pytest.raises(ModelError) as err:
        load_checkpoint(w)
    msg = _one_line(err)
    assert needle in msg and "m.json" in msg


def test_huge_grid_is_refused_before_allocating(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    w = _edit_meta(tmp_path, lambda m: m["grid"].update(resolution_m=1e-6))

    def no_alloc(*a: Any, **k: Any) -> None:
        raise AssertionError("allocated before the grid was checked")

    monkeypatch.setattr(ckmod, "StopLineUNet", no_alloc)
    monkeypatch.setattr(ckmod, "load_file", no_alloc)
    with pytest.raises(ModelError) as err:
        load_checkpoint(w)
    msg = _one_line(err)
    assert "cell limit" in msg and "GiB" in msg
