"""iter_predictions hands the grid's channel names to the predictor (so channel-subset checkpoints work)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mapcheck.config import Config
from mapcheck.grid.spec import GridSpec
from mapcheck.validate.inputs import LogInput
from mapcheck.validate.process import ReplayStats, iter_predictions

from .logs.helpers import write_log


class _Meta:
    path = Path("fake.safetensors")

    def __init__(self, inference: dict[str, object]) -> None:
        self.meta = {"inference": inference}


class _MarkingsOnly:
    """A predictor whose checkpoint takes only the markings channel, as an ablation's would."""

    spec = GridSpec()
    batch_size = 2
    threshold = 0.5

    def __init__(self) -> None:
        self.seen: list[tuple[str, ...]] = []
        self.checkpoint = _Meta({})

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


class _Tuned:
    spec = GridSpec()

    def __init__(self, inference: dict[str, object]) -> None:
        self.checkpoint = _Meta(inference)


def test_model_threshold_sources() -> None:
    from mapcheck.validate.process import model_threshold

    cfg = Config.default()
    assert model_threshold(_Tuned({"threshold": 0.8}), cfg) == 0.8
    assert model_threshold(_Tuned({}), cfg) == 0.5
    by_range = {"range_m": [5.0, 45.0], "threshold": [0.9, 0.6]}
    tmap = model_threshold(_Tuned({"threshold": 0.8, "threshold_by_range": by_range}), cfg)
    assert isinstance(tmap, np.ndarray) and tmap.shape == GridSpec().shape
    assert float(tmap.min()) == 0.6 and float(tmap.max()) == 0.9
    # a threshold in the config wins over what the checkpoint says
    assert model_threshold(_Tuned({"threshold_by_range": by_range}), cfg.merged({"model": {"threshold": 0.7}})) == 0.7


class _Marks:
    """A stand-in network whose output depends on its input (the markings channel), so batches can be told apart."""

    spec = GridSpec()
    batch_size = 2
    checkpoint = _Meta({})

    def predict(self, grids: np.ndarray, channels: Sequence[str] | None = None) -> np.ndarray:
        assert channels is not None
        return np.clip(grids[:, list(channels).index("markings")] * 3.0, 0.0, 1.0).astype(np.float32)


def test_inference_on_a_second_thread_gives_the_same_frames_in_order(tmp_path: Path) -> None:
    log = write_log(tmp_path / "a.mcap", n=75)  # 7.5 s at 1 Hz: 7 frames, batches of 2 and a last one of 1
    runs = {}
    for overlap in (False, True):
        cfg = Config.default().merged({"validate": {"overlap_inference": overlap}})
        runs[overlap] = list(iter_predictions(LogInput((log,)), _Marks(), cfg, ReplayStats()))
    a, b = runs[False], runs[True]
    assert len(a) == len(b) >= 5
    for (ga, pa, sa), (gb, pb, sb) in zip(a, b, strict=True):
        assert ga.stamp_ns == gb.stamp_ns
        assert np.array_equal(pa, pb)
        assert [s.as_array().tolist() for s in sa] == [s.as_array().tolist() for s in sb]
    assert [g.stamp_ns for g, _, _ in b] == sorted(g.stamp_ns for g, _, _ in b)
    # stopping early leaves no thread behind
    import threading

    it = iter_predictions(LogInput((log,)), _Marks(), Config.default(), ReplayStats())
    next(it)
    it.close()  # type: ignore[attr-defined]
    assert not [t for t in threading.enumerate() if t.name.startswith("mapcheck-infer")]
