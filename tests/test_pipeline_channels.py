"""iter_predictions hands the grid's channel names to the predictor (so channel-subset checkpoints work)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mapcheck.config import Config
from mapcheck.grid.spec import GridSpec
from mapcheck.pipeline import LogInput, ReplayStats, iter_predictions

from .logs.helpers import write_log


class _MarkingsOnly:
    """A predictor whose checkpoint takes only the markings channel, as an ablation's would."""

    spec = GridSpec()
    batch_size = 2
    threshold = 0.5

    def __init__(self) -> None:
        self.seen: list[tuple[str, ...]] = []

    def predict(self, grids: np.ndarray, channels: Sequence[str] | None = None) -> np.ndarray:
        assert channels is not None, "the grid's channel names must be passed"
        self.seen.append(tuple(channels))
        sel = grids[:, [list(channels).index("markings")]]
        return np.zeros((sel.shape[0], *sel.shape[2:]), np.float32)


def test_iter_predictions_passes_channel_names(tmp_path: Path) -> None:
    log = write_log(tmp_path / "a.mcap", n=30)
    pred = _MarkingsOnly()
    out = list(iter_predictions(LogInput((log,)), pred, Config.default(), ReplayStats()))
    assert out and pred.seen and all("markings" in c for c in pred.seen)


class _Meta:
    def __init__(self, inference: dict[str, object]) -> None:
        self.meta = {"inference": inference}


class _Tuned:
    spec = GridSpec()

    def __init__(self, inference: dict[str, object]) -> None:
        self.checkpoint = _Meta(inference)


def test_model_threshold_sources() -> None:
    from mapcheck.pipeline import model_threshold

    cfg = Config.default()
    assert model_threshold(_Tuned({"threshold": 0.8}), cfg) == 0.8
    assert model_threshold(_Tuned({}), cfg) == 0.5
    by_range = {"range_m": [5.0, 45.0], "threshold": [0.9, 0.6]}
    tmap = model_threshold(_Tuned({"threshold": 0.8, "threshold_by_range": by_range}), cfg)
    assert isinstance(tmap, np.ndarray) and tmap.shape == GridSpec().shape
    assert float(tmap.min()) == 0.6 and float(tmap.max()) == 0.9
    # a threshold in the config wins over what the checkpoint says
    assert model_threshold(_Tuned({"threshold_by_range": by_range}), cfg.merged({"model": {"threshold": 0.7}})) == 0.7
