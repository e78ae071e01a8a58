"""Inference: ``Predictor(ckpt).predict(grids)`` -> stop-line probabilities, segmentation head only.

On CPU the network runs in channels-last memory layout with BatchNorm folded into the convolutions (same
outputs to float rounding, about twice as fast on the 2-core machine; see docs/model.md). Batches are split
into chunks of ``batch_size``; everything runs under ``torch.inference_mode``.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from torch import nn

from mapcheck.errors import ModelError
from mapcheck.grid.spec import GridSpec
from mapcheck.model.checkpoint import Checkpoint, default_checkpoint, load_checkpoint
from mapcheck.model.loss import foreground_probability
from mapcheck.model.train import resolve_device
from mapcheck.model.unet import ConvBlock, StopLineUNet, check_input_size
from mapcheck.typing import Float32Array


def fold_batchnorm(model: StopLineUNet) -> StopLineUNet:
    """A copy of an eval-mode network with each (conv, BatchNorm) pair folded into one conv."""
    m = copy.deepcopy(model).eval()
    if m.cfg.norm != "batch":
        return m
    for block in m.modules():
        if not isinstance(block, ConvBlock):
            continue
        mods = list(block)
        new: list[nn.Module] = []
        for i in range(0, len(mods), 3):
            conv, bn, act = mods[i : i + 3]
            assert isinstance(conv, nn.Conv2d) and isinstance(bn, nn.BatchNorm2d)
            new += [torch.nn.utils.fusion.fuse_conv_bn_eval(conv, bn), nn.Identity(), act]
        for k, mod in enumerate(new):
            block._modules[str(k)] = mod
    return m


def _load(path: Path, channels: Sequence[str] | None, spec: GridSpec | None) -> Checkpoint:
    return load_checkpoint(path, channels=channels, spec=spec, device="cpu")


class Predictor:
    """A loaded checkpoint ready for batched inference."""

    def __init__(
        self,
        ckpt: str | Path | Checkpoint | None = None,
        *,
        threads: int | None = 2,
        device: str = "cpu",
        batch_size: int = 8,
        channels: Sequence[str] | None = None,
        spec: GridSpec | None = None,
        fold_bn: bool = True,
    ) -> None:
        if threads is not None:
            if threads < 1:
                raise ModelError(f"threads must be >= 1, got {threads}")
            torch.set_num_threads(threads)
        self.device = resolve_device(device)
        self.checkpoint = (
            ckpt
            if isinstance(ckpt, Checkpoint)
            else _load(default_checkpoint(ckpt), channels, spec)
        )
        self.channels = self.checkpoint.channels
        self.spec = self.checkpoint.spec
        self.batch_size = max(1, int(batch_size))
        net = self.checkpoint.model.eval()
        net = fold_batchnorm(net) if fold_bn else net
        self.channels_last = self.device.type == "cpu"
        net = net.to(self.device)
        if self.channels_last:
            net = net.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
        self.model: StopLineUNet = net

    def _tensor(self, x: np.ndarray) -> torch.Tensor:
        t = torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32)).to(self.device)
        return t.contiguous(memory_format=torch.channels_last) if self.channels_last else t

    def check(self, grids: np.ndarray, channels: Sequence[str] | None = None) -> np.ndarray:
        """Validate a (B, C, H, W) or (C, H, W) batch against the checkpoint; returns it as (B, C, H, W).

        With ``channels`` (the names of the grid's channels) the checkpoint's channels are picked by name, so a
        model trained on a channel subset (an ablation) runs on full fusion grids.
        """
        g = np.asarray(grids)
        if g.ndim == 3:
            g = g[None]
        if channels is not None:
            names = list(channels)
            if g.ndim != 4 or g.shape[1] != len(names):
                raise ModelError(f"grids of shape {g.shape} but {len(names)} channel names")
            missing = [c for c in self.channels if c not in names]
            if missing:
                raise ModelError(
                    f"the grid lacks the checkpoint's channels {missing}",
                    where=str(self.checkpoint.path),
                    hint="use a checkpoint trained on channels the grid has",
                )
            g = g[:, [names.index(c) for c in self.channels]]
        if g.ndim != 4 or g.shape[1] != len(self.channels):
            raise ModelError(
                f"grids of shape {g.shape} do not fit the checkpoint",
                hint=f"expected (B, {len(self.channels)}, H, W) with channels {list(self.channels)}",
            )
        check_input_size(int(g.shape[2]), int(g.shape[3]), self.model.multiple)
        return g

    def predict(self, grids: np.ndarray, channels: Sequence[str] | None = None) -> Float32Array:
        """(B, C, H, W) float32 grids -> (B, H, W) float32 stop-line probabilities; (C, H, W) gives (1, H, W).

        ``channels``: the grids' channel names, to select the checkpoint's channels (see ``check``).
        """
        g = self.check(grids, channels)
        out = np.empty((g.shape[0], g.shape[2], g.shape[3]), dtype=np.float32)
        with torch.inference_mode():
            for s in range(0, g.shape[0], self.batch_size):
                logits = self.model(self._tensor(g[s : s + self.batch_size]), heads=("seg",))["seg"]
                out[s : s + self.batch_size] = foreground_probability(logits).float().cpu().numpy()
        return out
