"""The joint loss: ENet-weighted cross-entropy (segmentation) + 0.5 L2(distance) + 0.5 L2(direction).

ENet class weighting (Paszke et al. 2016): ``w_class = 1 / ln(c + p_class)`` with ``c = 1.02`` and ``p_class``
the class's pixel frequency over the training set. The weighted cross-entropy is normalized by the sum of the
pixel weights (as torch's ``cross_entropy(weight=...)`` does), so its scale does not depend on the weights.
L2 terms are mean squared errors over all pixels.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import torch
from torch.nn import functional as tnf

from mapcheck.errors import ModelError

ENET_C = 1.02


def enet_class_weights(foreground_fraction: float, c: float = ENET_C) -> tuple[float, float]:
    """(w_background, w_foreground) = 1 / ln(c + p) for p = 1 - f and f."""
    f = float(foreground_fraction)
    if not 0.0 <= f <= 1.0 or not math.isfinite(f):
        raise ModelError(f"foreground fraction must be in [0, 1], got {foreground_fraction}")
    if c <= 1.0:
        raise ModelError(f"ENet constant c must be > 1, got {c}")
    return 1.0 / math.log(c + 1.0 - f), 1.0 / math.log(c + f)


@dataclass(frozen=True)
class LossWeights:
    """Class weights and the regression factors (the paper's lambda_1 = lambda_2 = 0.5)."""

    w_background: float = 1.0
    w_foreground: float = 1.0
    lambda_dist: float = 0.5
    lambda_dir: float = 0.5

    @classmethod
    def from_fraction(
        cls, foreground_fraction: float, lambda_dist: float = 0.5, lambda_dir: float = 0.5
    ) -> LossWeights:
        """ENet weights from the training set's foreground pixel fraction."""
        wb, wf = enet_class_weights(foreground_fraction)
        return cls(wb, wf, lambda_dist, lambda_dir)


def segmentation_loss(logits: torch.Tensor, mask: torch.Tensor, w: LossWeights) -> torch.Tensor:
    """Weighted cross-entropy; ``logits`` (B, 1|2, H, W), ``mask`` (B, H, W) in {0, 1}."""
    target = mask.long()
    if logits.shape[1] == 2:
        weight = torch.tensor([w.w_background, w.w_foreground], dtype=logits.dtype, device=logits.device)
        return tnf.cross_entropy(logits, target, weight=weight)
    if logits.shape[1] != 1:
        raise ModelError(f"segmentation logits must have 1 or 2 channels, got {logits.shape[1]}")
    tf = target.to(logits.dtype)
    pix_w = w.w_background + (w.w_foreground - w.w_background) * tf
    per_pixel = tnf.binary_cross_entropy_with_logits(logits[:, 0], tf, reduction="none")
    return (per_pixel * pix_w).sum() / pix_w.sum()


def joint_loss(
    outputs: Mapping[str, torch.Tensor], targets: Mapping[str, torch.Tensor], w: LossWeights
) -> tuple[torch.Tensor, dict[str, float]]:
    """Total loss over the heads present in ``outputs`` and its parts (floats, for logging).

    ``targets``: ``mask`` (B, H, W), ``dist`` (B, H, W), ``dir`` (B, 2, H, W).
    """
    seg = segmentation_loss(outputs["seg"], targets["mask"], w)
    total = seg
    parts = {"seg": float(seg.detach())}
    if "dist" in outputs:
        ld = tnf.mse_loss(outputs["dist"][:, 0], targets["dist"])
        total = total + w.lambda_dist * ld
        parts["dist"] = float(ld.detach())
    if "dir" in outputs:
        le = tnf.mse_loss(outputs["dir"], targets["dir"])
        total = total + w.lambda_dir * le
        parts["dir"] = float(le.detach())
    parts["total"] = float(total.detach())
    return total, parts


def foreground_probability(logits: torch.Tensor) -> torch.Tensor:
    """(B, H, W) probability of the stop-line class from 1- or 2-channel logits."""
    if logits.shape[1] == 2:
        return torch.softmax(logits, dim=1)[:, 1]
    return torch.sigmoid(logits[:, 0])
