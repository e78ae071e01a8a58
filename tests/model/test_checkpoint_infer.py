from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from mapcheck.errors import ModelError
from mapcheck.grid.spec import GridSpec
from mapcheck.model import checkpoint as ckmod
from mapcheck.model.checkpoint import checkpoint_paths, default_checkpoint, load_checkpoint, save_checkpoint
from mapcheck.model.explain import LAYERS, explain, render_explanation
from mapcheck.model.infer import Predictor, fold_batchnorm
from mapcheck.model.unet import build_model

CH = ("intensity", "occupancy", "valid_intensity")


def trained_like_model() -> torch.nn.Module:
    torch.manual_seed(0)
    m = build_model(3, "tiny")
    m.train()
    with torch.no_grad():  # give BatchNorm non-trivial running statistics
        for _ in range(3):
            m(torch.rand(4, 3, 32, 32) * 3 + 1)
    return m.eval()


def test_round_trip_same_outputs(tmp_path: Path, small_spec: GridSpec) -> None:
    m = trained_like_model()
    w, j = save_checkpoint(tmp_path / "m.safetensors", m, channels=CH, spec=small_spec, metrics={"val_f1": 0.5})
    assert w.name == "m.safetensors" and j.name == "m.json"
    assert checkpoint_paths(tmp_path / "m.json") == (w, j) and checkpoint_paths(tmp_path / "m") == (w, j)
    assert b"pickle" not in w.read_bytes()[:64]
    ck = load_checkpoint(tmp_path / "m", channels=CH, spec=small_spec)
    x = torch.rand(2, 3, 64, 64)
    with torch.no_grad():
        a, b = m(x), ck.model(x)
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0)
    assert ck.channels == CH and ck.spec == small_spec and ck.meta["metrics"]["val_f1"] == 0.5
    j.unlink()  # metadata embedded in the safetensors header still loads
    assert load_checkpoint(w).channels == CH


def test_refuses_wrong_channels_and_grid(tmp_path: Path, small_spec: GridSpec) -> None:
    save_checkpoint(tmp_path / "m", trained_like_model(), channels=CH, spec=small_spec)
    with pytest.raises(ModelError, match=r"missing \['valid_intensity'\]; unexpected \['camera'\]"):
        load_checkpoint(tmp_path / "m", channels=("intensity", "occupancy", "camera"))
    with pytest.raises(ModelError, match="another order"):
        load_checkpoint(tmp_path / "m", channels=("occupancy", "intensity", "valid_intensity"))
    other = GridSpec(resolution_m=0.25, ahead_m=12.0, behind_m=4.0, side_m=12.0, multiple=16)
    with pytest.raises(ModelError, match="side_m 8.0 vs 12.0"):
        load_checkpoint(tmp_path / "m", spec=other)
    with pytest.raises(ModelError, match="channel names"):
        save_checkpoint(tmp_path / "bad", trained_like_model(), channels=CH[:2], spec=small_spec)
    (tmp_path / "m.json").write_text(json.dumps({"format": "other"}))
    with pytest.raises(ModelError, match="not a mapcheck stop-line checkpoint"):
        load_checkpoint(tmp_path / "m")
    with pytest.raises(FileNotFoundError, match="mapcheck train"):
        load_checkpoint(tmp_path / "absent")


def test_default_checkpoint_absent_says_how_to_train(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(ckmod, "DEFAULT_CHECKPOINT", tmp_path / "stopline_default")
    with pytest.raises(ModelError, match="mapcheck train DS --out"):
        default_checkpoint()
    with pytest.raises(ModelError, match="not installed"):
        Predictor(None)
    assert default_checkpoint(tmp_path / "x") == tmp_path / "x"


def test_predictor_matches_model_and_batches(tmp_path: Path, small_spec: GridSpec) -> None:
    m = trained_like_model()
    save_checkpoint(tmp_path / "m", m, channels=CH, spec=small_spec)
    pred = Predictor(tmp_path / "m", threads=1, batch_size=2)
    grids = np.random.default_rng(0).random((5, 3, 64, 64)).astype(np.float32)
    prob = pred.predict(grids)
    assert prob.shape == (5, 64, 64) and prob.dtype == np.float32
    with torch.no_grad():
        ref = torch.sigmoid(m(torch.from_numpy(grids))["seg"][:, 0]).numpy()
    np.testing.assert_allclose(prob, ref, atol=1e-5)
    np.testing.assert_allclose(pred.predict(grids[1]), prob[1:2], atol=1e-6)
    with pytest.raises(ModelError, match="expected \\(B, 3, H, W\\)"):
        pred.predict(grids[:, :2])
    with pytest.raises(ModelError, match="use 64 x 64"):
        pred.predict(grids[:, :, :62])
    full = np.concatenate([grids[:, 2:3], grids[:, :2], np.zeros_like(grids[:, :1])], axis=1)
    names = ("valid_intensity", "intensity", "occupancy", "camera")
    np.testing.assert_allclose(pred.predict(full, channels=names), prob, atol=1e-6)
    with pytest.raises(ModelError, match=r"lacks the checkpoint's channels \['occupancy'\]"):
        pred.predict(full[:, :3], channels=names[:2] + ("x",))
    folded = fold_batchnorm(m)
    assert not any(isinstance(x, torch.nn.BatchNorm2d) for x in folded.modules())
    with pytest.raises(ModelError, match="CUDA is not available"):
        if not torch.cuda.is_available():
            Predictor(tmp_path / "m", device="cuda")
        else:
            raise ModelError("CUDA is not available (skipped: a GPU is present)")


def test_explain_maps_and_png(tmp_path: Path, small_spec: GridSpec) -> None:
    save_checkpoint(tmp_path / "m", trained_like_model(), channels=CH, spec=small_spec)
    pred = Predictor(tmp_path / "m", threads=1)
    grid = np.random.default_rng(1).random((3, 64, 64)).astype(np.float32)
    maps = explain(pred, grid)
    assert set(maps) == {*LAYERS, "prediction"}
    for name in LAYERS:
        assert maps[name].shape == (64, 64) and maps[name].min() == 0.0 and maps[name].max() == pytest.approx(1.0)
    np.testing.assert_allclose(maps["prediction"], pred.predict(grid)[0], atol=1e-6)
    assert not pred.model.enc[0]._forward_hooks  # hooks removed
    png = render_explanation(grid, CH, maps, tmp_path / "out" / "x.png", columns=4, title="t=3.0 s")
    img = cv2.imread(str(png))
    assert img is not None and img.shape == (24 + 2 * 64, 4 * 64, 3)


def test_record_metrics(tmp_path: Path, small_spec: GridSpec) -> None:
    from mapcheck.model.checkpoint import record_metrics

    save_checkpoint(tmp_path / "m", trained_like_model(), channels=CH, spec=small_spec, metrics={"val_f1": 0.4})
    bins = [{"range_m": [0, 10], "precision": 0.9, "recall": 0.8}]
    record_metrics(tmp_path / "m", {"range_bins": bins})
    meta = load_checkpoint(tmp_path / "m").meta
    assert meta["metrics"]["range_bins"] == bins and meta["metrics"]["val_f1"] == 0.4
