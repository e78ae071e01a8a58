from __future__ import annotations

import json
from pathlib import Path

import pytest

from mapcheck.cli import main
from mapcheck.errors import ConfigError, ModelError
from mapcheck.model.checkpoint import checkpoint_paths, load_checkpoint
from mapcheck.model.train import TrainConfig, resume_path, train


def tiny_cfg(**kw: object) -> TrainConfig:
    base = dict(
        model="tiny",
        epochs=2,
        batch_size=4,
        crop_hw=(32, 32),
        lr=5e-3,
        threads=1,
        split_by="town",
        val_groups=("beta",),
    )
    base.update(kw)
    return TrainConfig(**base)  # type: ignore[arg-type]


def test_train_writes_checkpoint_logs_f1_and_resumes(synthetic_ds: Path, tmp_path: Path) -> None:
    out = tmp_path / "ck" / "model"
    lines: list[str] = []
    m = train(synthetic_ds, out, tiny_cfg(), log=lines.append)
    assert m["epochs"] == 2 and len(m["history"]) == 2
    assert all("val_f1" in h and "loss_seg" in h and "loss_dir" in h for h in m["history"])
    assert lines[0].startswith("epoch 1/2 loss") and "val_f1" in lines[0]
    w, j = checkpoint_paths(out)
    assert w.is_file() and j.is_file() and resume_path(out).is_file()
    meta = json.loads(j.read_text())
    assert meta["data"]["train"]["towns"] == {"alpha": 8} and meta["data"]["val"]["towns"] == {"beta": 4}
    assert meta["metrics"]["epochs"] == 2 and meta["metrics"]["range_bins"] is None
    assert meta["heads"] == ["seg", "dist", "dir"]
    # resume: only epoch 3 runs; the loaded history continues
    lines.clear()
    m3 = train(synthetic_ds, out, tiny_cfg(epochs=3), log=lines.append)
    assert lines[0] == "resuming after epoch 2" and len(lines) == 2 and lines[1].startswith("epoch 3/3")
    assert [h["epoch"] for h in m3["history"]] == [1, 2, 3]
    assert m3["history"][:2] == m["history"][:2]
    with pytest.raises(ModelError, match="resume file belongs to another model"):
        train(synthetic_ds, out, tiny_cfg(epochs=4, model="small"))


def test_training_is_deterministic_on_cpu(synthetic_ds: Path, tmp_path: Path) -> None:
    a = train(synthetic_ds, tmp_path / "a", tiny_cfg(epochs=1, heads="S+D"))
    b = train(synthetic_ds, tmp_path / "b", tiny_cfg(epochs=1, heads="S+D"))
    keys = ("loss_total", "loss_seg", "loss_dist", "val_f1")
    assert [a["history"][0][k] for k in keys] == [b["history"][0][k] for k in keys]
    ck = load_checkpoint(tmp_path / "a")
    assert ck.cfg.heads == ("seg", "dist") and "dir" not in ck.model.heads


def test_train_config_file_and_errors(tmp_path: Path) -> None:
    p = tmp_path / "train.toml"
    p.write_text('[train]\nmodel = "tiny"\nepochs = 7\ncrop_hw = [64, 64]\n')
    cfg = TrainConfig.load(p, epochs=None, batch_size=2)
    assert cfg.model == "tiny" and cfg.epochs == 7 and cfg.crop_hw == (64, 64) and cfg.batch_size == 2
    p.write_text("[train]\nlearning_rate = 1.0\n")
    with pytest.raises(ConfigError, match="unknown \\[train\\] keys"):
        TrainConfig.load(p)
    with pytest.raises(ConfigError, match="split_by"):
        TrainConfig(split_by="city")


def test_cli_train(synthetic_ds: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "t.toml"
    cfg.write_text('[train]\ncrop_hw = [32, 32]\nbatch_size = 4\nthreads = 1\nval_groups = ["beta"]\n')
    out = tmp_path / "cli_model"
    rc = main(
        [
            "train",
            str(synthetic_ds),
            "--out",
            str(out),
            "--model",
            "tiny",
            "--epochs",
            "1",
            "--config",
            str(cfg),
            "--json",
        ]
    )
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert json.loads(captured.out)["epochs"] == 1
    assert "epoch 1/1" in captured.err
    rc = main(["train", str(synthetic_ds), "--out", str(out), "--model", "huge", "--fresh"])
    assert rc == 2 and "choose one of: tiny" in capsys.readouterr().err
    rc = main(["train", str(tmp_path / "nope"), "--out", str(out)])
    assert rc == 2 and "mapcheck dataset" in capsys.readouterr().err
    # --init: fine-tune from the checkpoint just written; one of another network is refused in one line
    args = ["train", str(synthetic_ds), "--epochs", "1", "--config", str(cfg), "--init", str(out)]
    rc = main([*args, "--out", str(tmp_path / "ft"), "--model", "tiny"])
    assert rc == 0 and f"starting from the weights of {out}" in capsys.readouterr().out
    rc = main([*args, "--out", str(tmp_path / "ft2"), "--model", "small"])
    err = capsys.readouterr().err
    assert rc != 0 and "init_from checkpoint has another network" in err and "Traceback" not in err


def test_worker_loading_gives_the_same_run(synthetic_ds: Path, tmp_path: Path) -> None:
    a = train(synthetic_ds, tmp_path / "a", tiny_cfg(epochs=1))
    b = train(synthetic_ds, tmp_path / "b", tiny_cfg(epochs=1, workers=1))
    assert a["history"][0]["loss_total"] == b["history"][0]["loss_total"]


def test_seg_bias_starts_at_weighted_prior() -> None:
    import math

    import torch

    from mapcheck.model.loss import LossWeights
    from mapcheck.model.train import init_seg_bias
    from mapcheck.model.unet import build_model

    w = LossWeights.from_fraction(0.001)
    m = build_model(3, "tiny")
    init_seg_bias(m, 0.001, w)
    p = float(torch.sigmoid(m.heads["seg"].bias.detach()[0]))
    want = w.w_foreground * 0.001 / (w.w_foreground * 0.001 + w.w_background * 0.999)
    assert math.isclose(p, want, rel_tol=1e-5) and p < 0.1


def test_cosine_schedule_runs_from_lr_to_lr_min() -> None:
    from mapcheck.model.train import lr_at

    c = TrainConfig(epochs=4, lr=1e-3, lr_min=1e-5, lr_schedule="cosine")
    lrs = [lr_at(c, e, s, 10) for e in range(1, 5) for s in range(10)]
    assert lrs[0] == pytest.approx(1e-3)
    assert lrs[-1] == pytest.approx(1e-5, abs=2e-6)
    assert all(a >= b for a, b in zip(lrs, lrs[1:], strict=False))
    assert lr_at(TrainConfig(lr=3e-4), 3, 5, 10) == 3e-4  # constant by default


def test_bad_schedule_is_a_config_error() -> None:
    with pytest.raises(ConfigError):
        TrainConfig(lr_schedule="step")
    with pytest.raises(ConfigError):
        TrainConfig(val_every=0)


def test_init_from_starts_from_a_checkpoint_and_refuses_another_network(synthetic_ds: Path, tmp_path: Path) -> None:
    import torch

    src = tmp_path / "src"
    train(synthetic_ds, src, tiny_cfg(epochs=1))
    lines: list[str] = []
    # zero epochs: the written checkpoint holds exactly the weights it started from
    train(synthetic_ds, tmp_path / "ft0", tiny_cfg(epochs=0, init_from=str(src)), log=lines.append)
    assert lines == [f"starting from the weights of {src}"]
    a, b = load_checkpoint(src).model.state_dict(), load_checkpoint(tmp_path / "ft0").model.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    # one epoch of fine-tuning moves them; a fresh start would give other weights
    train(synthetic_ds, tmp_path / "ft1", tiny_cfg(epochs=1, init_from=str(src)))
    c = load_checkpoint(tmp_path / "ft1").model.state_dict()
    assert any(not torch.equal(a[k], c[k]) for k in a)
    with pytest.raises(ModelError, match="init_from checkpoint has another network"):
        train(synthetic_ds, tmp_path / "bad", tiny_cfg(epochs=1, model="small", init_from=str(src)))
    with pytest.raises(ModelError, match="channels do not match"):
        train(synthetic_ds, tmp_path / "bad2", tiny_cfg(epochs=1, channels=("occupancy",), init_from=str(src)))
