"""Activation-based attention maps (Zagoruyko & Komodakis 2017), as in the paper's visual interpretation.

For a layer's activation A (C, h, w) the map is ``mean_c |A_c|^p`` (p = 2 by default), resized to the grid and
scaled to [0, 1]. Three layers: ``low`` (first encoder block, full resolution), ``middle`` (the bottleneck)
and ``high`` (the last decoder block, before the heads).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import torch

from mapcheck.errors import ModelError
from mapcheck.io import write_bytes_atomic
from mapcheck.model.infer import Predictor
from mapcheck.model.shards import is_signed
from mapcheck.typing import Float32Array

LAYERS = ("low", "middle", "high")


def attention_map(activation: torch.Tensor, p: float = 2.0) -> torch.Tensor:
    """(B, C, h, w) activation -> (B, h, w) mean over channels of |a|^p."""
    return activation.abs().pow(p).mean(dim=1)


def _normalize(a: np.ndarray) -> Float32Array:
    lo, hi = float(a.min()), float(a.max())
    return ((a - lo) / (hi - lo) if hi > lo else np.zeros_like(a)).astype(np.float32)


def explain(
    predictor: Predictor, grid: np.ndarray, p: float = 2.0, channels: Sequence[str] | None = None
) -> dict[str, Float32Array]:
    """Attention maps of the low, middle and high layers plus ``prediction``, each (H, W) float32 in [0, 1].

    ``channels``: the grid's channel names, when it has more channels than the checkpoint (see ``Predictor.check``).
    """
    g = predictor.check(grid, channels)
    if g.shape[0] != 1:
        raise ModelError(f"explain takes one grid, got a batch of {g.shape[0]}")
    h, w = int(g.shape[2]), int(g.shape[3])
    acts: dict[str, torch.Tensor] = {}
    handles = []
    for name, layer in predictor.model.layer_for_explain().items():

        def hook(_m: torch.nn.Module, _inp: object, out: torch.Tensor, name: str = name) -> None:
            acts[name] = attention_map(out.float(), p)

        handles.append(layer.register_forward_hook(hook))
    try:
        prob = predictor.predict(g)[0]
    finally:
        for hd in handles:
            hd.remove()
    maps: dict[str, Float32Array] = {}
    for name in LAYERS:
        a = acts[name][0].cpu().numpy().astype(np.float32)
        maps[name] = _normalize(cv2.resize(a, (w, h), interpolation=cv2.INTER_LINEAR))
    maps["prediction"] = prob.astype(np.float32)
    return maps


def _tile(img01: np.ndarray, label: str, colormap: int | None) -> np.ndarray:
    u8 = np.round(np.clip(img01, 0.0, 1.0) * 255).astype(np.uint8)
    bgr = cv2.applyColorMap(u8, colormap) if colormap is not None else cv2.cvtColor(u8, cv2.COLOR_GRAY2BGR)
    bgr = np.ascontiguousarray(bgr)
    cv2.rectangle(bgr, (0, 0), (bgr.shape[1] - 1, 18), (0, 0, 0), thickness=-1)
    cv2.putText(bgr, label[:32], (3, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 255, 255), 1, cv2.LINE_AA)
    cv2.rectangle(bgr, (0, 0), (bgr.shape[1] - 1, bgr.shape[0] - 1), (80, 80, 80), 1)
    return bgr


def render_explanation(
    grid: np.ndarray,
    channels: Sequence[str],
    maps: dict[str, np.ndarray],
    out_png: str | Path,
    *,
    columns: int = 5,
    title: str = "",
) -> Path:
    """Write a PNG: the input channels (grey; [0, 1], signed ones [-1, 1]), the attention maps and the prediction."""
    g = np.asarray(grid, dtype=np.float32)
    if g.ndim == 4:
        g = g[0]
    if g.shape[0] != len(channels):
        raise ModelError(f"{g.shape[0]} grid channels but {len(channels)} names")
    tiles = [_tile(0.5 + 0.5 * g[i] if is_signed(name) else g[i], name, None) for i, name in enumerate(channels)]
    for name in (*LAYERS, "prediction"):
        if name in maps:
            label = f"attention {name}" if name in LAYERS else "prediction p(stop line)"
            tiles.append(_tile(np.asarray(maps[name]), label, cv2.COLORMAP_INFERNO))
    h, w = tiles[0].shape[:2]
    rows = -(-len(tiles) // columns)
    top = 24 if title else 0
    canvas = np.full((top + rows * h, columns * w, 3), 32, dtype=np.uint8)
    for k, t in enumerate(tiles):
        r, c = divmod(k, columns)
        canvas[top + r * h : top + (r + 1) * h, c * w : (c + 1) * w] = t
    if title:
        cv2.putText(canvas, title[:120], (4, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    ok, buf = cv2.imencode(".png", canvas)
    if not ok:
        raise ModelError("PNG encoding failed", where=str(out_png))
    write_bytes_atomic(out_png, buf.tobytes())
    return Path(out_png)
