"""Training: Adam (lr 1e-4, weight decay 2e-4), batch 16, the joint loss, per-epoch validation F1, resumable.

``train(dataset_dir, out_ckpt, cfg)`` writes ``out_ckpt`` (.safetensors + .json) with the weights of the epoch
with the best validation pixel F1 (the last epoch without validation), and a resume file
``<out_ckpt>.resume.safetensors`` (last weights, Adam state, epoch, history; safetensors, no pickle). A second
call with more ``epochs`` continues from there. Everything random is seeded; on CPU a run is deterministic for
a given thread count.
"""

from __future__ import annotations

import json
import math
import time
import tomllib
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import safe_open

from mapcheck.errors import ConfigError, InputNotFoundError, ModelError
from mapcheck.io import write_text_atomic
from mapcheck.model.augment import AugmentConfig
from mapcheck.model.checkpoint import checkpoint_paths, save_checkpoint
from mapcheck.model.dataset import SampleDataset, open_dataset, split_samples
from mapcheck.model.loss import LossWeights, joint_loss
from mapcheck.model.shards import Manifest
from mapcheck.model.targets import TargetConfig
from mapcheck.model.train_steps import (
    batch_loader,
    batches_of,
    init_weights,
    load_resume,
    pixel_scores,
    resume_path,
    save_resume,
)
from mapcheck.model.unet import ModelConfig, StopLineUNet, check_input_size, model_config, parse_heads


@dataclass(frozen=True)
class TrainConfig:
    """Training settings; a TOML file's ``[train]`` table sets any of them (``TrainConfig.load``)."""

    model: str = "default"
    heads: str = "S+E+D"
    base_width: int = 0  # 0: from the named model config
    depth: int = 0
    norm: str = ""
    channels: tuple[str, ...] = ()  # () = all dataset channels, in dataset order
    epochs: int = 30
    batch_size: int = 16
    lr: float = 1e-4
    weight_decay: float = 2e-4
    crop_hw: tuple[int, int] = (160, 128)  # (0, 0) = full grid
    split_by: str = "town"  # town | log | none
    val_groups: tuple[str, ...] = ()
    val_fraction: float = 0.2
    d_thresh: int = 10
    dir_norm: float = 10.0
    lambda_dist: float = 0.5
    lambda_dir: float = 0.5
    rotate_prob: float = 2.0 / 3.0
    max_rotate_deg: float = 45.0
    channel_dropout_p: float = 0.1
    max_steps_per_epoch: int = 0  # 0 = whole training split each epoch
    lr_schedule: str = "constant"  # constant | cosine (per step, from lr down to lr_min over all epochs)
    lr_min: float = 1e-5
    val_every: int = 1  # validate every k epochs, and always after the last one
    targets_in_crop: bool = False  # compute distance/direction targets on the training window, not the full grid
    threshold: float = 0.5
    seed: int = 0
    threads: int = 2
    device: str = "cpu"
    workers: int = 0  # DataLoader worker processes (0: load in the training process)
    init_from: str = ""  # a checkpoint whose weights start the run (fine-tuning); same model, channels and grid

    def __post_init__(self) -> None:
        if self.epochs < 0 or self.batch_size < 1 or self.threads < 1 or self.workers < 0:
            raise ConfigError("train.epochs must be >= 0, train.batch_size and train.threads >= 1")
        if not (self.lr > 0 and self.weight_decay >= 0):
            raise ConfigError("train.lr must be > 0 and train.weight_decay >= 0")
        if self.split_by not in ("town", "log", "none"):
            raise ConfigError(f"train.split_by must be town, log or none, got {self.split_by!r}")
        if self.lr_schedule not in ("constant", "cosine") or self.val_every < 1 or not self.lr_min >= 0:
            raise ConfigError("train.lr_schedule must be constant or cosine, train.val_every >= 1, train.lr_min >= 0")
        if self.device not in ("cpu", "cuda") and not self.device.startswith("cuda:"):
            raise ConfigError(f"train.device must be cpu or cuda, got {self.device!r}")
        parse_heads(self.heads)
        object.__setattr__(self, "crop_hw", tuple(int(v) for v in self.crop_hw))
        object.__setattr__(self, "channels", tuple(self.channels))
        object.__setattr__(self, "val_groups", tuple(self.val_groups))

    @classmethod
    def load(cls, path: str | Path | None, **overrides: Any) -> TrainConfig:
        """Defaults, overlaid with the ``[train]`` table of a TOML file, then with ``overrides`` (None skipped)."""
        values: dict[str, Any] = {}
        if path is not None:
            p = Path(path)
            if not p.is_file():
                raise InputNotFoundError(f"train config not found: {p}", hint="check the --config path")
            try:
                values = dict(tomllib.loads(p.read_text(encoding="utf-8")).get("train", {}))
            except tomllib.TOMLDecodeError as exc:
                raise ConfigError(f"train config is not valid TOML ({exc})", where=str(p)) from exc
            known = {f.name for f in fields(cls)}
            bad = sorted(set(values) - known)
            if bad:
                raise ConfigError(
                    f"unknown [train] keys {bad}", where=str(p), hint=f"known: {', '.join(sorted(known))}"
                )
        values.update({k: v for k, v in overrides.items() if v is not None})
        try:
            return cls(**values)
        except TypeError as exc:
            raise ConfigError(f"invalid train config ({exc})", where=str(path)) from exc

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields."""
        d = asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    def model_cfg(self) -> ModelConfig:
        """The ModelConfig: the named one with this config's heads and non-zero overrides."""
        over: dict[str, Any] = {"heads": parse_heads(self.heads)}
        if self.base_width:
            over["base_width"] = self.base_width
        if self.depth:
            over["depth"] = self.depth
        if self.norm:
            over["norm"] = self.norm
        return model_config(self.model, **over)


def init_seg_bias(model: StopLineUNet, foreground_fraction: float, w: LossWeights) -> None:
    """Start the segmentation head at the class-weighted stop-line prior instead of p = 0.5.

    With pixel weights the loss is minimal, for a constant output, at p = w_fg f / (w_fg f + w_bg (1 - f)).
    """
    f = min(max(foreground_fraction, 1e-6), 1 - 1e-6)
    p = w.w_foreground * f / (w.w_foreground * f + w.w_background * (1 - f))
    logit = math.log(p / (1 - p))
    head = model.heads["seg"]
    bias = head.bias if isinstance(head, torch.nn.Conv2d) else None
    if bias is None:
        return
    with torch.no_grad():
        if bias.numel() == 1:
            bias.fill_(logit)
        else:
            bias.copy_(torch.tensor([0.0, logit], dtype=bias.dtype))


def resolve_device(name: str) -> torch.device:
    """A torch device; asking for CUDA on a machine without one is a ModelError."""
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ModelError(f"device {name!r} requested but CUDA is not available", hint="use --device cpu")
    return torch.device(name)



# long: one run's state (model, optimiser, resume file, best epoch) is threaded through this loop; the steps are
# in _train_epoch and model/train_steps.py
def train(
    dataset_dir: str | Path,
    out_ckpt: str | Path,
    cfg: TrainConfig | None = None,
    *,
    resume: bool = True,
    log: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Train a network on a dataset folder and write the checkpoint; returns the metrics (also in its JSON)."""
    c = cfg or TrainConfig()
    say = log or (lambda _msg: None)
    device = resolve_device(c.device)
    torch.set_num_threads(c.threads)
    torch.manual_seed(c.seed)
    channels_last = device.type == "cpu"
    manifest = open_dataset(dataset_dir)
    if not manifest.samples:
        raise ModelError("the dataset has no samples", where=str(dataset_dir))
    if c.split_by == "none":
        train_idx, val_idx = list(range(len(manifest.samples))), list[int]()
    else:
        train_idx, val_idx = split_samples(
            manifest, c.split_by, val=c.val_groups or None, val_fraction=c.val_fraction, seed=c.seed
        )
    channels = c.channels or manifest.channels
    mcfg = c.model_cfg()
    spec = manifest.spec
    check_input_size(spec.height, spec.width, mcfg.multiple)
    tcfg = TargetConfig(c.d_thresh, c.dir_norm)
    train_ds, val_ds = _datasets(c, manifest, train_idx, val_idx, channels, tcfg, mcfg.multiple)
    weights = LossWeights.from_fraction(manifest.foreground_fraction(train_idx), c.lambda_dist, c.lambda_dir)
    model = StopLineUNet(len(channels), mcfg).to(device)
    if channels_last:
        model = model.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
    init_seg_bias(model, manifest.foreground_fraction(train_idx), weights)
    if c.init_from:
        init_weights(model, c.init_from, channels, spec, mcfg)
        say(f"starting from the weights of {c.init_from}")
    opt = torch.optim.Adam(model.parameters(), lr=c.lr, weight_decay=c.weight_decay)
    rpath = resume_path(out_ckpt)
    state: dict[str, Any] = {"epoch": 0, "history": [], "best_f1": -1.0, "best_epoch": 0}
    identity = {"model": mcfg.to_dict(), "channels": list(channels), "train_idx": len(train_idx), "seed": c.seed}
    if resume and rpath.is_file():
        _check_resume_identity(rpath, identity)
        state = load_resume(rpath, model, opt)
        say(f"resuming after epoch {state['epoch']}")
    data_summary = {
        "dataset": Path(dataset_dir).name,  # the folder name: no machine path in a shipped checkpoint
        "train": manifest.summary(train_idx),
        "val": manifest.summary(val_idx),
        "split_by": c.split_by,
        "class_weights": [weights.w_background, weights.w_foreground],
    }
    t_start = time.perf_counter()

    def save(epochs_done: int, metrics: dict[str, Any]) -> None:
        save_checkpoint(
            out_ckpt,
            model,
            channels=channels,
            spec=spec,
            targets=tcfg,
            data=data_summary,
            train={**c.to_dict(), "epochs_done": epochs_done},
            metrics=metrics,
        )

    for epoch in range(state["epoch"] + 1, c.epochs + 1):
        t0 = time.perf_counter()
        train_ds.set_epoch(epoch)
        order = list(np.random.default_rng([c.seed, epoch]).permutation(len(train_ds)))
        batches = batches_of(order, c.batch_size)
        if c.max_steps_per_epoch:
            batches = batches[: c.max_steps_per_epoch]
        sums = _train_epoch(model, opt, batch_loader(train_ds, batches, c.workers, device, channels_last), c, epoch,
                            len(batches), weights)
        rec: dict[str, Any] = {
            "epoch": epoch,
            "steps": len(batches),
            **{f"loss_{k}": v / max(1, len(batches)) for k, v in sums.items()},
        }
        if len(val_ds) and (epoch % c.val_every == 0 or epoch == c.epochs):
            scores = pixel_scores(model, val_ds, c.batch_size, c.threshold, device, channels_last)
            rec.update({f"val_{k}": v for k, v in scores.items()})
        rec["seconds"] = time.perf_counter() - t0
        state["history"].append(rec)
        state["epoch"] = epoch
        f1 = rec.get("val_f1", -1.0)
        improved = not len(val_ds) or ("val_f1" in rec and f1 > state["best_f1"])
        if improved:
            state["best_f1"], state["best_epoch"] = f1, epoch
        say(_epoch_line(rec, c.epochs))
        metrics = _metrics(state, len(val_ds) > 0)
        if improved:
            save(epoch, metrics)
        save_resume(rpath, model, opt, {**state, "identity": identity})
    metrics = _metrics(state, len(val_ds) > 0)
    w_path, m_path = checkpoint_paths(out_ckpt)
    if not w_path.is_file():
        save(state["epoch"], metrics)
    else:
        meta = json.loads(m_path.read_text(encoding="utf-8"))
        meta["metrics"] = {**meta.get("metrics", {}), **metrics}
        write_text_atomic(m_path, json.dumps(meta, indent=2, sort_keys=True) + "\n")
    metrics["seconds_this_run"] = time.perf_counter() - t_start
    return metrics


def _datasets(
    c: TrainConfig,
    manifest: Manifest,
    train_idx: Sequence[int],
    val_idx: Sequence[int],
    channels: Sequence[str],
    tcfg: TargetConfig,
    multiple: int,
) -> tuple[SampleDataset, SampleDataset]:
    """The training set (augmented, optionally cropped) and the validation set (full grids)."""
    spec = manifest.spec
    crop = None if c.crop_hw in ((0, 0), (spec.height, spec.width)) else c.crop_hw
    if crop is not None:
        check_input_size(crop[0], crop[1], multiple)
    groups_info = manifest.info.get("channel_groups")
    groups = tuple(tuple(v) for v in groups_info.values()) if isinstance(groups_info, dict) else None
    aug = AugmentConfig(c.rotate_prob, c.max_rotate_deg, c.channel_dropout_p, groups)
    train_ds = SampleDataset(
        manifest, train_idx, targets=tcfg, augment=aug, crop_hw=crop, channels=channels, seed=c.seed,
        targets_in_crop=c.targets_in_crop,
    )
    return train_ds, SampleDataset(manifest, val_idx, targets=tcfg, channels=channels, seed=c.seed)


def _check_resume_identity(rpath: Path, identity: dict[str, Any]) -> None:
    """Refuse a resume file made with another model, channel set, split or seed."""
    with safe_open(str(rpath), framework="pt") as f:
        stored = json.loads((f.metadata() or {}).get("mapcheck_resume", "{}")).get("identity")
    if stored != identity:
        raise ModelError(
            "the resume file belongs to another model, channel set, split or seed",
            where=str(rpath),
            hint="delete it to start afresh or use the settings it was made with",
        )


def _train_epoch(
    model: StopLineUNet,
    opt: torch.optim.Optimizer,
    batches: Iterator[dict[str, torch.Tensor]],
    c: TrainConfig,
    epoch: int,
    n_steps: int,
    weights: LossWeights,
) -> dict[str, float]:
    """One pass over the training batches; the summed loss parts."""
    model.train()
    sums: dict[str, float] = {}
    for step, b in enumerate(batches):
        for group in opt.param_groups:
            group["lr"] = lr_at(c, epoch, step, n_steps)
        out = model(b["x"])
        loss, parts = joint_loss(out, b, weights)
        if not math.isfinite(parts["total"]):
            raise ModelError(f"training diverged at epoch {epoch} (loss {parts['total']})", hint="lower train.lr")
        opt.zero_grad(set_to_none=True)
        loss.backward()  # type: ignore[no-untyped-call]
        opt.step()
        for k, v in parts.items():
            sums[k] = sums.get(k, 0.0) + v
    return sums


def _epoch_line(rec: dict[str, Any], epochs: int) -> str:
    """The progress line of one epoch."""
    f1 = rec.get("val_f1", -1.0)
    return (
        f"epoch {rec['epoch']}/{epochs} loss {rec.get('loss_total', float('nan')):.4f}"
        + "".join(f" {k} {rec[f'loss_{k}']:.4f}" for k in ("seg", "dist", "dir") if f"loss_{k}" in rec)
        + (f" val_f1 {f1:.3f} p {rec['val_precision']:.3f} r {rec['val_recall']:.3f}" if "val_f1" in rec else "")
        + f" ({rec['seconds']:.1f} s)"
    )


def lr_at(c: TrainConfig, epoch: int, step: int, steps_per_epoch: int) -> float:
    """The learning rate of ``step`` (0-based) in ``epoch`` (1-based): constant, or cosine from lr to lr_min."""
    if c.lr_schedule == "constant":
        return c.lr
    total = max(1, c.epochs * steps_per_epoch)
    done = min(total, (epoch - 1) * steps_per_epoch + step)
    return c.lr_min + 0.5 * (c.lr - c.lr_min) * (1.0 + math.cos(math.pi * done / total))


def _metrics(state: dict[str, Any], has_val: bool) -> dict[str, Any]:
    hist = state["history"]
    best = next((h for h in hist if h["epoch"] == state["best_epoch"]), hist[-1] if hist else {})
    out: dict[str, Any] = {"epochs": state["epoch"], "history": hist, "best_epoch": state["best_epoch"]}
    if hist:
        out["train_loss"] = hist[-1].get("loss_total")
    if has_val and best:
        out.update(
            {
                "val_f1": best.get("val_f1"),
                "val_precision": best.get("val_precision"),
                "val_recall": best.get("val_recall"),
            }
        )
    return out
