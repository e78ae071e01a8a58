from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from mapcheck.errors import ModelError
from mapcheck.grid.spec import GridSpec
from mapcheck.model.loss import LossWeights, enet_class_weights, joint_loss, segmentation_loss
from mapcheck.model.targets import make_targets
from mapcheck.model.unet import build_model


def test_enet_weights() -> None:
    wb, wf = enet_class_weights(0.01)
    assert wb == pytest.approx(1 / math.log(1.02 + 0.99))
    assert wf == pytest.approx(1 / math.log(1.03))
    assert wf > 30 * wb / 2
    with pytest.raises(ModelError):
        enet_class_weights(1.5)


def test_weighted_bce_matches_two_class_ce_weighting() -> None:
    torch.manual_seed(0)
    mask = (torch.rand(2, 8, 8) > 0.9).to(torch.uint8)
    logit = torch.randn(2, 1, 8, 8)
    w = LossWeights(1.5, 20.0)
    two = torch.cat([torch.zeros_like(logit), logit], dim=1)  # softmax over (0, z) == sigmoid(z)
    assert float(segmentation_loss(logit, mask, w)) == pytest.approx(float(segmentation_loss(two, mask, w)), rel=1e-5)


def test_joint_loss_parts_weighted_by_half() -> None:
    out = {"seg": torch.zeros(1, 1, 4, 4), "dist": torch.ones(1, 1, 4, 4), "dir": torch.zeros(1, 2, 4, 4)}
    tgt = {"mask": torch.zeros(1, 4, 4), "dist": torch.zeros(1, 4, 4), "dir": torch.ones(1, 2, 4, 4)}
    total, parts = joint_loss(out, tgt, LossWeights())
    assert parts["seg"] == pytest.approx(math.log(2))
    assert parts["dist"] == pytest.approx(1.0) and parts["dir"] == pytest.approx(1.0)
    assert float(total) == pytest.approx(math.log(2) + 0.5 + 0.5)
    _, seg_only = joint_loss({"seg": out["seg"]}, tgt, LossWeights())
    assert set(seg_only) == {"seg", "total"}


def test_loss_falls_when_overfitting_tiny_set(small_spec: GridSpec, make_sample) -> None:
    torch.manual_seed(0)
    rng = np.random.default_rng(1)
    xs, ts = [], []
    for _ in range(8):
        g, m = make_sample(small_spec, rng)
        xs.append(torch.from_numpy(g))
        ts.append({k: torch.from_numpy(v) for k, v in make_targets(m).items()})
    x = torch.stack(xs)
    tgt = {k: torch.stack([t[k] for t in ts]) for k in ts[0]}
    w = LossWeights.from_fraction(float(tgt["mask"].float().mean()))
    model = build_model(3, "tiny")
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    losses = []
    for _ in range(60):
        loss, _ = joint_loss(model(x), tgt, w)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < 0.5 * losses[0], losses[::10]
    model.eval()
    with torch.no_grad():
        prob = torch.sigmoid(model(x, heads=("seg",))["seg"][:, 0])
    pred, gt = prob > 0.5, tgt["mask"] > 0
    recall = float((pred & gt).sum()) / float(gt.sum())
    assert recall > 0.8
