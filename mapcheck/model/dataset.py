"""The torch Dataset over a dataset folder (format: :mod:`mapcheck.model.shards`)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from mapcheck.errors import ModelError
from mapcheck.model.augment import AugmentConfig, augment_sample, crop_window
from mapcheck.model.shards import (
    DATASET_FORMAT,
    MANIFEST,
    Manifest,
    SampleMeta,
    ShardWriter,
    open_dataset,
    split_samples,
)
from mapcheck.model.targets import TargetConfig, make_targets
from mapcheck.typing import Float32Array

__all__ = [
    "DATASET_FORMAT",
    "MANIFEST",
    "Manifest",
    "SampleDataset",
    "SampleMeta",
    "ShardWriter",
    "open_dataset",
    "split_samples",
]


class SampleDataset(Dataset[dict[str, torch.Tensor]]):
    """Samples as tensors: ``x`` (C, H, W) float32, ``mask`` (H, W) uint8, ``dist`` (H, W), ``dir`` (2, H, W).

    ``channels`` selects (and orders) input channels for ablations; ``augment`` applies rotation and channel
    dropout; ``crop_hw`` cuts a random training window. Randomness depends only on (seed, epoch, index):
    call ``set_epoch`` each epoch.
    """

    def __init__(
        self,
        data: str | Path | Manifest,
        indices: Sequence[int] | None = None,
        *,
        targets: TargetConfig | None = None,
        augment: AugmentConfig | None = None,
        crop_hw: tuple[int, int] | None = None,
        channels: Sequence[str] | None = None,
        seed: int = 0,
        targets_in_crop: bool = False,
    ) -> None:
        self.manifest = data if isinstance(data, Manifest) else open_dataset(data)
        self.indices = list(range(len(self.manifest.samples)) if indices is None else indices)
        self.targets = targets or TargetConfig()
        self.augment = augment
        self.crop_hw = crop_hw
        self.targets_in_crop = targets_in_crop
        self.seed = seed
        self.epoch = 0
        names = list(self.manifest.channels)
        self.channels = tuple(channels) if channels is not None else tuple(names)
        unknown = [c for c in self.channels if c not in names]
        if unknown:
            raise ModelError(f"channels {unknown} are not in the dataset", hint=f"it has {names}")
        self._sel = np.asarray([names.index(c) for c in self.channels], dtype=np.int64)
        if crop_hw is not None and (crop_hw[0] > self.manifest.spec.height or crop_hw[1] > self.manifest.spec.width):
            raise ModelError(
                f"crop {crop_hw} is larger than the grid {self.manifest.spec.shape}",
                hint="set [train] crop_hw to a smaller size or to [0, 0] for full grids",
            )
        self._open: dict[str, Any] = {}
        self._pid = os.getpid()

    def set_epoch(self, epoch: int) -> None:
        """Select the epoch's augmentation draws."""
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.indices)

    def load_raw(self, i: int) -> tuple[Float32Array, np.ndarray]:
        """Sample ``i`` of this dataset as stored: (C_selected, H, W) float32 inputs and the (H, W) mask."""
        s = self.manifest.samples[self.indices[i]]
        if self._pid != os.getpid():  # a forked DataLoader worker: never share the parent's open files
            self._open, self._pid = {}, os.getpid()
        npz = self._open.get(s.shard)
        if npz is None:
            npz = np.load(self.manifest.root / "shards" / s.shard, allow_pickle=False)
            self._open[s.shard] = npz
        x = npz[f"x_{s.index:05d}"][self._sel]
        xf = self.manifest.dequantize(x, self._sel)
        return xf, np.asarray(npz[f"m_{s.index:05d}"])

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        x, mask = self.load_raw(i)
        rng = np.random.default_rng([self.seed, self.epoch, self.indices[i]])
        if self.augment is not None:
            x, mask = augment_sample(x, mask, self.manifest.spec, self.channels, self.augment, rng)
        if self.crop_hw is not None and self.targets_in_crop:
            # Targets of the window itself: the direction map points to lines the network's input contains.
            fg_prob = self.augment.crop_fg_prob if self.augment is not None else 0.5
            r0, c0 = crop_window(mask, self.crop_hw, rng, fg_prob)
            h, w = self.crop_hw
            x = x[:, r0 : r0 + h, c0 : c0 + w]
            t = make_targets(np.ascontiguousarray(mask[r0 : r0 + h, c0 : c0 + w]), self.targets)
        elif self.crop_hw is not None:
            t = make_targets(mask, self.targets)
            fg_prob = self.augment.crop_fg_prob if self.augment is not None else 0.5
            r0, c0 = crop_window(t["mask"], self.crop_hw, rng, fg_prob)
            h, w = self.crop_hw
            x = x[:, r0 : r0 + h, c0 : c0 + w]
            t = {
                "mask": t["mask"][r0 : r0 + h, c0 : c0 + w],
                "dist": t["dist"][r0 : r0 + h, c0 : c0 + w],
                "dir": t["dir"][:, r0 : r0 + h, c0 : c0 + w],
            }
        else:
            t = make_targets(mask, self.targets)
        return {
            "x": torch.from_numpy(np.ascontiguousarray(x)),
            "mask": torch.from_numpy(np.ascontiguousarray(t["mask"])),
            "dist": torch.from_numpy(np.ascontiguousarray(t["dist"])),
            "dir": torch.from_numpy(np.ascontiguousarray(t["dir"])),
        }
