"""The joint-learning UNet: one encoder-decoder backbone, three heads (segmentation, distance, direction).

Paper notation for the heads: S = segmentation, D = distance map, E = direction map; the ablation runs are
``S``, ``S+D``, ``S+E`` and ``S+E+D``. Only the segmentation head runs at inference (``forward(x, heads=("seg",))``).

Input: (B, C, H, W) float32 with H and W divisible by ``2 ** depth``. Outputs (dict by head name):
``seg`` (B, 1, H, W) logit (or (B, 2, H, W) class logits with ``seg_classes=2``), ``dist`` (B, 1, H, W),
``dir`` (B, 2, H, W) (row, col) components.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any

import torch
from torch import nn
from torch.nn import functional as tnf

from mapcheck.errors import ModelError

HEAD_NAMES: tuple[str, ...] = ("seg", "dist", "dir")
HEAD_CHANNELS: dict[str, int] = {"dist": 1, "dir": 2}
# Paper ablation names -> heads (S segmentation, D distance map, E direction map).
HEAD_SETS: dict[str, tuple[str, ...]] = {
    "S": ("seg",),
    "S+D": ("seg", "dist"),
    "S+E": ("seg", "dir"),
    "S+E+D": ("seg", "dist", "dir"),
}


def parse_heads(heads: str | Sequence[str]) -> tuple[str, ...]:
    """Heads from a paper name (``"S+E+D"``) or a list of head names; always includes and starts with ``seg``."""
    if isinstance(heads, str):
        key = heads.strip().upper().replace(" ", "")
        key = "S+E+D" if key in ("S+D+E",) else key
        if key in HEAD_SETS:
            return HEAD_SETS[key]
        names: Sequence[str] = [h.strip() for h in heads.split(",") if h.strip()]
    else:
        names = list(heads)
    bad = [h for h in names if h not in HEAD_NAMES]
    if bad or "seg" not in names:
        raise ModelError(
            f"invalid heads {heads!r}",
            hint=f"use one of {', '.join(HEAD_SETS)} or a list of {', '.join(HEAD_NAMES)} that includes 'seg'",
        )
    return tuple(h for h in HEAD_NAMES if h in names)


@dataclass(frozen=True)
class ModelConfig:
    """Backbone and heads; ``in_channels`` comes from the data, not from here."""

    name: str = "custom"
    base_width: int = 16
    depth: int = 4
    norm: str = "batch"  # batch | group
    groups: int = 4  # GroupNorm groups (a divisor of base_width)
    max_width: int = 256
    seg_classes: int = 1  # 1: one logit + weighted BCE; 2: two logits + weighted CE
    heads: tuple[str, ...] = HEAD_SETS["S+E+D"]

    def __post_init__(self) -> None:
        if self.base_width < 1 or self.depth < 1 or self.depth > 7 or self.max_width < self.base_width:
            raise ModelError(f"invalid model config {self.name!r}: base_width {self.base_width}, depth {self.depth}")
        if self.norm not in ("batch", "group"):
            raise ModelError(f"invalid norm {self.norm!r} in model config {self.name!r}", hint="use batch or group")
        if self.norm == "group" and self.base_width % self.groups:
            raise ModelError(f"GroupNorm groups {self.groups} do not divide base_width {self.base_width}")
        if self.seg_classes not in (1, 2):
            raise ModelError(f"seg_classes must be 1 or 2, got {self.seg_classes}")
        object.__setattr__(self, "heads", parse_heads(tuple(self.heads)))

    @property
    def multiple(self) -> int:
        """Grid rows and columns must be multiples of this."""
        return int(2**self.depth)

    def widths(self) -> list[int]:
        """Feature channels per level, 0 (full resolution) to depth (bottleneck)."""
        return [min(self.base_width * 2**i, self.max_width) for i in range(self.depth + 1)]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields."""
        d = asdict(self)
        d["heads"] = list(self.heads)
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelConfig:
        """Inverse of ``to_dict``; unknown keys are an error."""
        known = set(cls.__dataclass_fields__)
        bad = sorted(set(data) - known)
        if bad:
            raise ModelError(f"unknown model config keys {bad}", hint=f"known keys: {', '.join(sorted(known))}")
        d = dict(data)
        if "heads" in d:
            d["heads"] = parse_heads(d["heads"] if isinstance(d["heads"], str) else tuple(d["heads"]))
        return cls(**d)


MODEL_CONFIGS: dict[str, ModelConfig] = {
    "tiny": ModelConfig(name="tiny", base_width=4, depth=2, norm="batch"),
    "small": ModelConfig(name="small", base_width=8, depth=4, norm="batch"),
    "default": ModelConfig(name="default", base_width=8, depth=5, norm="batch"),
    "wide": ModelConfig(name="wide", base_width=16, depth=5, norm="batch"),
}


def model_config(name: str, **overrides: Any) -> ModelConfig:
    """A registered config by name, optionally with fields replaced; unknown names list the choices."""
    if name not in MODEL_CONFIGS:
        raise ModelError(f"unknown model config {name!r}", hint=f"choose one of: {', '.join(MODEL_CONFIGS)}")
    cfg = MODEL_CONFIGS[name]
    return replace(cfg, **overrides) if overrides else cfg


def check_input_size(height: int, width: int, multiple: int) -> None:
    """Raise ModelError unless both sizes are positive multiples of ``multiple``; the message names the size to use."""
    if height > 0 and width > 0 and height % multiple == 0 and width % multiple == 0:
        return

    def up(n: int) -> int:
        return max(multiple, -(-n // multiple) * multiple)

    def down(n: int) -> int:
        return max(multiple, n // multiple * multiple)

    raise ModelError(
        f"grid of {height} x {width} cells does not fit the network (rows and columns must be multiples of {multiple})",
        hint=f"use {up(height)} x {up(width)} (pad) or {down(height)} x {down(width)} (crop) cells",
    )


def _norm(cfg: ModelConfig, channels: int) -> nn.Module:
    if cfg.norm == "group":
        return nn.GroupNorm(min(cfg.groups, channels), channels)
    return nn.BatchNorm2d(channels)


class ConvBlock(nn.Sequential):
    """Two (3x3 conv, norm, ReLU) layers."""

    def __init__(self, cin: int, cout: int, cfg: ModelConfig) -> None:
        super().__init__(
            nn.Conv2d(cin, cout, 3, padding=1, bias=False),
            _norm(cfg, cout),
            nn.ReLU(inplace=True),
            nn.Conv2d(cout, cout, 3, padding=1, bias=False),
            _norm(cfg, cout),
            nn.ReLU(inplace=True),
        )


class StopLineUNet(nn.Module):
    """UNet backbone (max-pool down, bilinear up, skip concatenation) with 1x1-conv heads."""

    def __init__(self, in_channels: int, cfg: ModelConfig) -> None:
        super().__init__()
        if in_channels < 1:
            raise ModelError(f"the network needs at least one input channel, got {in_channels}")
        self.in_channels = in_channels
        self.cfg = cfg
        w = cfg.widths()
        self.enc = nn.ModuleList([ConvBlock(in_channels, w[0], cfg)])
        for i in range(1, cfg.depth + 1):
            self.enc.append(ConvBlock(w[i - 1], w[i], cfg))
        self.dec = nn.ModuleList([ConvBlock(w[i + 1] + w[i], w[i], cfg) for i in reversed(range(cfg.depth))])
        out_ch = {"seg": cfg.seg_classes, **HEAD_CHANNELS}
        self.heads = nn.ModuleDict({h: nn.Conv2d(w[0], out_ch[h], 1) for h in cfg.heads})

    @property
    def multiple(self) -> int:
        """Input rows and columns must be multiples of this."""
        return self.cfg.multiple

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """The backbone's full-resolution features (B, base_width, H, W)."""
        if x.ndim != 4 or x.shape[1] != self.in_channels:
            raise ModelError(
                f"network input must be (B, {self.in_channels}, H, W), got {tuple(x.shape)}",
                hint="pass a batch of grids with the checkpoint's channels",
            )
        check_input_size(int(x.shape[2]), int(x.shape[3]), self.multiple)
        skips: list[torch.Tensor] = []
        h = x
        for i, block in enumerate(self.enc):
            if i:
                h = tnf.max_pool2d(h, 2)
            h = block(h)
            skips.append(h)
        for j, block in enumerate(self.dec):
            skip = skips[self.cfg.depth - 1 - j]
            h = tnf.interpolate(h, size=skip.shape[2:], mode="bilinear", align_corners=False)
            h = block(torch.cat([h, skip], dim=1))
        return h

    def forward(self, x: torch.Tensor, heads: Sequence[str] | None = None) -> dict[str, torch.Tensor]:
        """Run the backbone and the requested heads (default: all configured ones)."""
        want = self.cfg.heads if heads is None else tuple(heads)
        missing = [h for h in want if h not in self.heads]
        if missing:
            raise ModelError(f"heads {missing} are not part of this model", hint=f"it has {list(self.heads)}")
        f = self.features(x)
        return {h: self.heads[h](f) for h in want}

    def layer_for_explain(self) -> dict[str, nn.Module]:
        """The low, middle and high layers whose activations explain() turns into attention maps."""
        return {"low": self.enc[0], "middle": self.enc[self.cfg.depth], "high": self.dec[-1]}


def build_model(in_channels: int, cfg: ModelConfig | str) -> StopLineUNet:
    """A fresh network for ``in_channels`` inputs from a config or a registered config name."""
    return StopLineUNet(in_channels, model_config(cfg) if isinstance(cfg, str) else cfg)


def count_parameters(model: nn.Module) -> int:
    """Trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
