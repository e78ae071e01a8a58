"""Checkpoints: weights in safetensors plus JSON metadata beside them; never pickle.

A checkpoint ``NAME`` is two files: ``NAME.safetensors`` (the state dict; the metadata JSON is also embedded in
its header under ``mapcheck``) and ``NAME.json`` (the same metadata, for people and tools). ``NAME`` may be given
with either suffix or none. Metadata keys: ``format``, ``channels``, ``grid`` (GridSpec dict), ``in_channels``,
``model`` (ModelConfig dict), ``heads``, ``targets``, ``data`` (summary), ``train`` (settings and epochs done),
``source_revision`` (``git rev-parse HEAD`` or null), ``metrics`` (history, best validation F1 and
``range_bins``, filled by evaluation later).
"""

from __future__ import annotations

import json
import math
import re
import subprocess
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from mapcheck.errors import InputError, InputNotFoundError, ModelError
from mapcheck.grid.spec import GridSpec
from mapcheck.io import atomic_path, write_text_atomic
from mapcheck.model.targets import TargetConfig
from mapcheck.model.unet import ModelConfig, StopLineUNet

FORMAT = "mapcheck.stopline/1"
MAX_GRID_CELLS = 1 << 26  # 8192 x 8192 cells; the default grid has 81,920
_GRID_KEYS = ("resolution_m", "ahead_m", "behind_m", "side_m")
DEFAULT_CHECKPOINT = Path(__file__).resolve().parent.parent / "data" / "stopline_default"


def checkpoint_paths(path: str | Path) -> tuple[Path, Path]:
    """(weights .safetensors, metadata .json) of a checkpoint name given with or without a suffix."""
    p = Path(path)
    stem = p.with_suffix("") if p.suffix in (".safetensors", ".json") else p
    return stem.with_name(stem.name + ".safetensors"), stem.with_name(stem.name + ".json")


def source_revision() -> str | None:
    """``git rev-parse HEAD`` of the source tree, or None outside a git checkout."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    rev = out.stdout.strip()
    return rev if out.returncode == 0 and rev else None


@dataclass
class Checkpoint:
    """A loaded network with what it was trained on."""

    model: StopLineUNet
    channels: tuple[str, ...]
    spec: GridSpec
    cfg: ModelConfig
    targets: TargetConfig
    meta: dict[str, Any]
    path: Path


def save_checkpoint(
    path: str | Path,
    model: StopLineUNet,
    *,
    channels: Sequence[str],
    spec: GridSpec,
    targets: TargetConfig | None = None,
    data: dict[str, Any] | None = None,
    train: dict[str, Any] | None = None,
    metrics: dict[str, Any] | None = None,
) -> tuple[Path, Path]:
    """Write weights then metadata, each atomically; returns both paths."""
    if len(channels) != model.in_channels:
        raise ModelError(f"{len(channels)} channel names for a network with {model.in_channels} inputs")
    tcfg = targets or TargetConfig()
    meta: dict[str, Any] = {
        "format": FORMAT,
        "channels": list(channels),
        "in_channels": model.in_channels,
        "grid": spec.to_dict(),
        "model": model.cfg.to_dict(),
        "heads": list(model.cfg.heads),
        "targets": {"d_thresh": tcfg.d_thresh, "dir_norm": tcfg.dir_norm},
        "data": data or {},
        "train": train or {},
        "source_revision": source_revision(),
        "metrics": {"range_bins": None, **(metrics or {})},
    }
    text = json.dumps(meta, indent=2, sort_keys=True)
    w_path, m_path = checkpoint_paths(path)
    tensors = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    with atomic_path(w_path) as tmp:
        save_file(tensors, str(tmp), metadata={"mapcheck": text})
    write_text_atomic(m_path, text + "\n")
    return w_path, m_path


def _read_meta(w_path: Path, m_path: Path) -> dict[str, Any]:
    try:
        if m_path.is_file():
            meta = json.loads(m_path.read_text(encoding="utf-8"))
        else:
            from safetensors import safe_open

            with safe_open(str(w_path), framework="pt") as f:
                meta = json.loads((f.metadata() or {})["mapcheck"])
    except (OSError, ValueError, KeyError, SafetensorError) as exc:
        raise ModelError(
            f"checkpoint metadata unreadable ({exc})", where=str(m_path), hint="re-save the checkpoint"
        ) from exc
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ModelError(
            f"not a mapcheck stop-line checkpoint (format {meta.get('format') if isinstance(meta, dict) else None!r})",
            where=str(m_path),
            hint=f"expected format {FORMAT}",
        )
    return meta


def _meta_error(what: str, where: str) -> ModelError:
    return ModelError(f"checkpoint metadata {what}", where=where, hint="re-save it with `mapcheck train`")


def _typed(meta: dict[str, Any], key: str, typ: type, where: str) -> Any:
    """``meta[key]`` when present and of type ``typ`` (bools are not numbers); else a one-line ModelError."""
    if key not in meta:
        raise _meta_error(f"lacks {key!r}", where)
    value = meta[key]
    if isinstance(value, bool) or not (isinstance(value, typ) or (typ is float and isinstance(value, int))):
        raise _meta_error(f"{key!r} is {type(value).__name__} {str(value)[:40]!r}, expected {typ.__name__}", where)
    return value


def _checked_grid(grid: dict[str, Any], in_channels: int, where: str) -> GridSpec:
    """The GridSpec of the metadata, refused before anything is allocated when it is absurdly large."""
    vals = {k: float(_typed(grid, k, float, where)) for k in _GRID_KEYS if k in grid}
    bad = [k for k, v in vals.items() if not (math.isfinite(v) and v >= 0) or (k == "resolution_m" and v <= 0)]
    if "multiple" in grid and _typed(grid, "multiple", int, where) < 1:
        bad.append("multiple")
    if bad:
        raise _meta_error(f"grid {bad[0]} is {grid[bad[0]]}, expected a positive number", where)
    d = GridSpec()
    res = vals.get("resolution_m", d.resolution_m)
    cells = ((vals.get("ahead_m", d.ahead_m) + vals.get("behind_m", d.behind_m)) / res) * (
        2 * vals.get("side_m", d.side_m) / res)
    if cells > MAX_GRID_CELLS:
        gib = cells * in_channels * 4 / 2**30
        raise _meta_error(f"grid of {cells:.3g} cells at {res:g} m ({gib:.3g} GiB per frame) is above the "
                          f"{MAX_GRID_CELLS} cell limit", where)
    try:
        return GridSpec.from_dict(grid)
    except (InputError, TypeError, ValueError) as exc:
        raise _meta_error(f"grid is invalid ({exc})", where) from exc


def _checked_meta(meta: dict[str, Any], where: str) -> tuple[tuple[str, ...], GridSpec, ModelConfig, TargetConfig]:
    """Channels, grid, model and target config of checkpoint metadata; missing or mistyped keys are ModelErrors."""
    channels = _typed(meta, "channels", list, where)
    n_in = _typed(meta, "in_channels", int, where)
    if not all(isinstance(c, str) for c in channels) or n_in != len(channels) or n_in < 1:
        raise _meta_error(f"has {n_in} in_channels but channels {str(channels)[:80]}", where)
    spec = _checked_grid(_typed(meta, "grid", dict, where), n_in, where)
    model = _typed(meta, "model", dict, where)
    targets = _typed(meta, "targets", dict, where) if "targets" in meta else {}
    try:
        return tuple(channels), spec, ModelConfig.from_dict(model), TargetConfig(**targets)
    except (InputError, TypeError, ValueError) as exc:  # ModelError is an InputError
        what = exc.what if isinstance(exc, InputError) else str(exc)
        raise _meta_error(f"model or targets are invalid ({what})", where) from exc


def _check_finite(state: dict[str, torch.Tensor], where: str) -> None:
    """Refuse weights with NaN or infinite values, naming the first such tensor."""
    for name, t in state.items():
        if t.is_floating_point() and not bool(torch.isfinite(t).all()):
            n = int((~torch.isfinite(t)).sum())
            raise ModelError(f"checkpoint tensor {name!r} has {n} NaN or infinite value(s)", where=where,
                             hint="the training diverged or the file is damaged; use another checkpoint")


def channel_difference(expected: Sequence[str], got: Sequence[str]) -> str:
    """A human summary of how two channel lists differ ('' when equal)."""
    exp, have = list(expected), list(got)
    if exp == have:
        return ""
    missing = [c for c in exp if c not in have]
    extra = [c for c in have if c not in exp]
    parts = []
    if missing:
        parts.append(f"missing {missing}")
    if extra:
        parts.append(f"unexpected {extra}")
    if not parts:
        parts.append(f"same names in another order: checkpoint {exp}, grid {have}")
    return "; ".join(parts)


_SIZE_MISMATCH = re.compile(
    r"size mismatch for ([\w.]+): copying a param with shape torch\.Size\((\[[^\]]*\])\) from checkpoint, "
    r"the shape in current model is torch\.Size\((\[[^\]]*\])\)"
)
_KEYS = re.compile(r"(Missing|Unexpected) key\(s\) in state_dict: ([^\n]*?)\.?\s*$", re.MULTILINE)


def _one_line_weights_error(exc: ModelError, path: Path, cause: BaseException) -> ModelError:
    """The several-line torch ``load_state_dict`` report as one line naming the first tensor that does not fit."""
    w_path, m_path = checkpoint_paths(path)
    text = str(cause)
    sizes = _SIZE_MISMATCH.findall(text)
    keys = _KEYS.findall(text)
    if not sizes and not keys:
        return ModelError(" ".join(exc.what.split()), where=exc.where, hint=exc.hint)
    if sizes:
        name, have, want = sizes[0]
        what = f"tensor {name} is {have} in the weights but {want} for the model its metadata {m_path.name} describes"
        more = len(sizes) - 1 + len(keys)
    else:
        kind, names = keys[0]
        first = names.split(",")[0].strip().strip('"')
        n = names.count(",") + 1
        what = f"{kind.lower()} tensor {first} ({n} in all) for the model its metadata {m_path.name} describes"
        more = len(keys) - 1
    return ModelError(
        f"checkpoint weights do not fit their metadata: {what}" + (f" ({more} more mismatch(es))" if more else ""),
        where=str(w_path),
        hint=f"restore the {m_path.name} saved with these weights, or delete it to use the copy embedded in "
        "the weights file, or re-save the checkpoint with `mapcheck train`",
    )



def load_checkpoint(
    path: str | Path,
    *,
    channels: Sequence[str] | None = None,
    spec: GridSpec | None = None,
    device: str | torch.device = "cpu",
) -> Checkpoint:
    """Load a checkpoint; refuse it (ModelError) when ``channels`` or ``spec`` differ from what it was trained on."""
    w_path, m_path = checkpoint_paths(path)
    if not w_path.is_file():
        raise InputNotFoundError(
            f"checkpoint not found: {w_path}", hint="train one with `mapcheck train DS --out CKPT`"
        )
    meta = _read_meta(w_path, m_path)
    ck_channels, ck_spec, cfg, tcfg = _checked_meta(meta, str(m_path if m_path.is_file() else w_path))
    if channels is not None:
        diff = channel_difference(ck_channels, channels)
        if diff:
            raise ModelError(
                f"checkpoint channels do not match the grid: {diff}",
                where=str(w_path),
                hint="use a checkpoint trained on these channels or retrain with `mapcheck train`",
            )
    if spec is not None and spec != ck_spec:
        a, b = ck_spec.to_dict(), spec.to_dict()
        diff = ", ".join(f"{k} {a[k]} vs {b.get(k)}" for k in a if a[k] != b.get(k))
        raise ModelError(
            f"checkpoint grid differs from the grid asked for (checkpoint vs grid: {diff})",
            where=str(w_path),
            hint="use the [grid] settings the checkpoint was trained with",
        )
    model = StopLineUNet(len(ck_channels), cfg)
    try:
        state = load_file(str(w_path), device="cpu")
        _check_finite(state, str(w_path))
        model.load_state_dict(state, strict=True)
    except (SafetensorError, OSError, RuntimeError) as exc:
        err = ModelError(f"checkpoint weights unreadable or mismatched ({exc})", where=str(w_path))
        raise (_one_line_weights_error(err, w_path, exc) if "\n" in err.message else err) from exc
    model.to(device).eval()
    return Checkpoint(model, ck_channels, ck_spec, cfg, tcfg, meta, w_path)


def default_checkpoint(path: str | Path | None = None) -> Path:
    """The checkpoint to use: ``path`` if given, else the packaged default; a clear error if it is absent."""
    if path is not None:
        return Path(path)
    w_path, _ = checkpoint_paths(DEFAULT_CHECKPOINT)
    if not w_path.is_file():
        raise ModelError(
            "the default stop-line checkpoint is not installed",
            where=str(w_path),
            hint="train it with `mapcheck dataset LOG... --map MAP --out DS` then "
            f"`mapcheck train DS --out {DEFAULT_CHECKPOINT}` (see docs/model.md), or pass --model CKPT",
        )
    return DEFAULT_CHECKPOINT


def record_metrics(path: str | Path, metrics: dict[str, Any]) -> Path:
    """Merge ``metrics`` (e.g. ``{"range_bins": [...]}`` from evaluation) into a checkpoint's JSON metadata.

    The sidecar JSON is what loaders read first; the copy embedded in the weights file keeps the training metrics.
    """
    return update_meta(path, "metrics", metrics)


def update_meta(path: str | Path, section: str, values: dict[str, Any]) -> Path:
    """Merge ``values`` into one section (``metrics``, ``inference``) of a checkpoint's sidecar JSON, atomically."""
    w_path, m_path = checkpoint_paths(path)
    meta = _read_meta(w_path, m_path)
    meta[section] = {**(meta.get(section) or {}), **values}
    write_text_atomic(m_path, json.dumps(meta, indent=2, sort_keys=True) + "\n")
    return m_path
