"""What the pipeline needs of a stop-line predictor (torch-free: ``mapcheck.model.infer.Predictor`` is one)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from mapcheck.grid.spec import GridSpec


class CheckpointInfo(Protocol):
    """A loaded checkpoint's file and its JSON metadata."""

    @property
    def path(self) -> Path:
        """The weights file."""

    @property
    def meta(self) -> dict[str, Any]:
        """The checkpoint's metadata (inference threshold, metrics, grid)."""


class StopLinePredictor(Protocol):
    """Per-cell stop-line probabilities for a batch of grids of ``spec``'s geometry."""

    @property
    def spec(self) -> GridSpec:
        """The grid geometry the network was trained on."""

    @property
    def batch_size(self) -> int:
        """Grids per forward pass."""

    @property
    def checkpoint(self) -> CheckpointInfo:
        """The loaded checkpoint."""

    def predict(self, grids: np.ndarray, channels: Sequence[str] | None = None) -> np.ndarray:
        """(B, H, W) probabilities for (B, C, H, W) grids whose channels are named ``channels``."""
        ...
