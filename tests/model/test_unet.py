from __future__ import annotations

import pytest
import torch

from mapcheck.errors import ModelError
from mapcheck.model.unet import (
    HEAD_SETS,
    MODEL_CONFIGS,
    ModelConfig,
    build_model,
    check_input_size,
    count_parameters,
    model_config,
    parse_heads,
)


@pytest.mark.parametrize("heads", list(HEAD_SETS))
def test_heads_shapes(heads: str) -> None:
    torch.manual_seed(0)
    m = build_model(5, model_config("tiny", heads=parse_heads(heads))).eval()
    out = m(torch.rand(2, 5, 32, 48))
    assert set(out) == set(HEAD_SETS[heads])
    assert out["seg"].shape == (2, 1, 32, 48)
    if "dist" in out:
        assert out["dist"].shape == (2, 1, 32, 48)
    if "dir" in out:
        assert out["dir"].shape == (2, 2, 32, 48)


def test_inference_runs_seg_head_only() -> None:
    m = build_model(3, "tiny").eval()
    called: list[str] = []
    for name, head in m.heads.items():
        head.register_forward_hook(lambda *_a, name=name: called.append(name))
    out = m(torch.rand(1, 3, 16, 16), heads=("seg",))
    assert list(out) == ["seg"] and called == ["seg"]


def test_two_class_seg_and_group_norm() -> None:
    m = build_model(2, ModelConfig(base_width=4, depth=2, norm="group", groups=2, seg_classes=2))
    assert m(torch.rand(1, 2, 16, 16))["seg"].shape == (1, 2, 16, 16)
    assert isinstance(m.enc[0][1], torch.nn.GroupNorm)


def test_bad_grid_size_names_the_size_to_use() -> None:
    m = build_model(3, ModelConfig(base_width=4, depth=4))
    with pytest.raises(ModelError, match=r"multiples of 16.*use 336 x 256 \(pad\) or 320 x 256 \(crop\)"):
        m(torch.rand(1, 3, 321, 256))
    with pytest.raises(ModelError, match=r"\(B, 3, H, W\)"):
        m(torch.rand(1, 4, 32, 32))
    check_input_size(320, 256, 32)
    with pytest.raises(ModelError, match="use 32 x 32"):
        check_input_size(0, 10, 32)


def test_registry_error_lists_choices_and_heads_parsing() -> None:
    with pytest.raises(ModelError, match="choose one of: tiny, small, default"):
        model_config("huge")
    assert parse_heads("s+e+d") == ("seg", "dist", "dir")
    assert parse_heads("S+E") == ("seg", "dir")
    assert parse_heads(["dir", "seg"]) == ("seg", "dir")
    with pytest.raises(ModelError, match="includes 'seg'"):
        parse_heads(["dist"])
    with pytest.raises(ModelError, match="unknown model config keys"):
        ModelConfig.from_dict({"bogus": 1})
    cfg = MODEL_CONFIGS["default"]
    assert ModelConfig.from_dict(cfg.to_dict()) == cfg
    assert count_parameters(build_model(3, "tiny")) < count_parameters(build_model(3, "default"))
