"""Training helpers: the resume file, initial weights, batching and the validation pixel scores."""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import torch
from safetensors import safe_open
from safetensors.torch import save_file
from torch.utils.data import DataLoader

from mapcheck.errors import ModelError
from mapcheck.grid.spec import GridSpec
from mapcheck.io import atomic_path
from mapcheck.model.checkpoint import checkpoint_paths, load_checkpoint
from mapcheck.model.dataset import SampleDataset
from mapcheck.model.loss import foreground_probability
from mapcheck.model.unet import ModelConfig, StopLineUNet


def resume_path(out_ckpt: str | Path) -> Path:
    """The side file holding last weights and optimizer state."""
    w, _ = checkpoint_paths(out_ckpt)
    return w.with_name(w.name.replace(".safetensors", ".resume.safetensors"))


def save_resume(path: Path, model: StopLineUNet, opt: torch.optim.Optimizer, state: dict[str, Any]) -> None:
    """Last weights, Adam state and ``state`` into a safetensors resume file (no pickle), atomically."""
    tensors = {f"model.{k}": v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    osd = opt.state_dict()
    scalars: dict[str, Any] = {}
    for pid, st in osd["state"].items():
        for name, val in st.items():
            if isinstance(val, torch.Tensor):
                tensors[f"optim.{pid}.{name}"] = val.detach().cpu().contiguous()
            else:
                scalars[f"{pid}.{name}"] = val
    meta = {**state, "param_groups": osd["param_groups"], "optim_scalars": scalars}
    with atomic_path(path) as tmp:
        save_file(tensors, str(tmp), metadata={"mapcheck_resume": json.dumps(meta)})


def load_resume(path: Path, model: StopLineUNet, opt: torch.optim.Optimizer) -> dict[str, Any]:
    """Restore weights and Adam state from a resume file; returns the training state stored with them."""
    with safe_open(str(path), framework="pt") as f:
        meta: dict[str, Any] = json.loads((f.metadata() or {})["mapcheck_resume"])
        tensors = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118 (safe_open has no __iter__)
    model.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model.")}, strict=True)
    state: dict[int, dict[str, Any]] = {}
    for k, v in tensors.items():
        if k.startswith("optim."):
            _, pid, name = k.split(".", 2)
            state.setdefault(int(pid), {})[name] = v
    for k, val in meta.pop("optim_scalars").items():
        pid, name = k.split(".", 1)
        state.setdefault(int(pid), {})[name] = val
    opt.load_state_dict({"state": state, "param_groups": meta.pop("param_groups")})
    return meta


def init_weights(
    model: StopLineUNet, path: str, channels: Sequence[str], spec: GridSpec, mcfg: ModelConfig
) -> None:
    """Copy a checkpoint's weights into ``model``; refuse one of another model, channel set or grid."""
    ck = load_checkpoint(path, channels=channels, spec=spec)
    if ck.cfg != mcfg:
        raise ModelError(
            f"init_from checkpoint has another network ({ck.cfg.to_dict()} vs {mcfg.to_dict()})",
            where=str(ck.path),
            hint="set [train] model/heads/base_width/depth/norm to the checkpoint's or drop init_from",
        )
    model.load_state_dict(ck.model.state_dict(), strict=True)


def batches_of(order: Sequence[int], batch_size: int) -> list[list[int]]:
    """``order`` cut into batches of ``batch_size`` (the last may be shorter)."""
    return [list(order[i : i + batch_size]) for i in range(0, len(order), batch_size)]


def _collate(
    ds: SampleDataset, idx: Sequence[int], device: torch.device, channels_last: bool
) -> dict[str, torch.Tensor]:
    items = [ds[i] for i in idx]
    out = {k: torch.stack([it[k] for it in items]).to(device) for k in items[0]}
    if channels_last:
        out["x"] = out["x"].contiguous(memory_format=torch.channels_last)
    return out


def batch_loader(
    ds: SampleDataset, batches: list[list[int]], workers: int, device: torch.device, channels_last: bool
) -> Iterator[dict[str, torch.Tensor]]:
    """Batches in order; with ``workers`` > 0 loaded by a torch DataLoader in worker processes (same samples)."""
    if workers <= 0:
        for idx in batches:
            yield _collate(ds, idx, device, channels_last)
        return
    loader = DataLoader(ds, batch_sampler=batches, num_workers=workers, prefetch_factor=2)
    for b in loader:
        out = {k: v.to(device) for k, v in b.items()}
        if channels_last:
            out["x"] = out["x"].contiguous(memory_format=torch.channels_last)
        yield out


@torch.inference_mode()
def pixel_scores(
    model: StopLineUNet, ds: SampleDataset, batch_size: int, threshold: float, device: torch.device, channels_last: bool
) -> dict[str, float]:
    """Pixel precision, recall and F1 of the segmentation head over a dataset (full grids, no augmentation)."""
    was_training = model.training
    model.eval()
    tp = fp = fn = 0
    for idx in batches_of(range(len(ds)), batch_size):
        b = _collate(ds, idx, device, channels_last)
        pred = foreground_probability(model(b["x"], heads=("seg",))["seg"]) >= threshold
        gt = b["mask"] > 0
        tp += int((pred & gt).sum())
        fp += int((pred & ~gt).sum())
        fn += int((~pred & gt).sum())
    model.train(was_training)
    p = tp / (tp + fp) if tp + fp else 0.0
    r = tp / (tp + fn) if tp + fn else 0.0
    return {"precision": p, "recall": r, "f1": 2 * p * r / (p + r) if p + r else 0.0}
