"""Training augmentation (numpy + OpenCV, no torch): rotation about the ego and channel-group dropout.

Rotation: the whole scene turns by ``angle`` degrees about the ego origin (the grid point at ego x = y = 0,
i.e. continuous cell (ahead_m / res, side_m / res)); positive angles turn it counter-clockwise seen from above
(ego +x towards +y). Inputs are resampled bilinearly, the mask by nearest neighbour with the same matrix, so
both stay aligned. Targets are then recomputed from the rotated mask. Cells rotated in from outside the grid
hold "not observed": 0, except ``occupancy``, which is 0.5 there when the lidar channel has data (fusion's
unknown). The traffic direction channels (``traffic_cos``,
``traffic_sin``: a vector relative to the ego heading) are turned by the same angle, so traffic still runs
along the rotated roads. The grid is 320 x 256 and not centred on the ego, so 90-degree turns would move most of
the view out of the grid; the default recipe draws up to 45 degrees, which covers the 60-120 degree crossings
of towns the training towns do not have. With ``rotate_prob = 2/3`` two thirds of the draws are rotated copies,
the paper's "augment data 3 times".

Channel dropout: channels are grouped by sensor (``default_channel_groups``); each group is zeroed with
probability ``channel_dropout_p``, its validity flags included (fusion convention: 1 = valid, 0 = no data), so
the network learns what a log missing a sensor looks like.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from mapcheck.grid.spec import GridSpec
from mapcheck.typing import Float32Array


@dataclass(frozen=True)
class AugmentConfig:
    """Augmentation settings; ``groups`` None derives channel groups from the channel names."""

    rotate_prob: float = 2.0 / 3.0
    max_rotate_deg: float = 45.0
    channel_dropout_p: float = 0.1
    groups: tuple[tuple[str, ...], ...] | None = None
    crop_fg_prob: float = 0.5  # a training crop is centred on a random stop-line pixel this often


UNOBSERVED: dict[str, float] = {"occupancy": 0.5}  # a channel's value where the fusion saw nothing, if not 0


def _group_key(name: str) -> str:
    tokens = [t for t in name.lower().replace("-", "_").split("_") if t and t not in ("valid", "validity", "flag")]
    return tokens[0] if tokens else name


def default_channel_groups(channels: Sequence[str]) -> tuple[tuple[str, ...], ...]:
    """Group channels by their first name token, ignoring 'valid' ('traffic_cos', 'valid_traffic' -> 'traffic')."""
    groups: dict[str, list[str]] = {}
    for c in channels:
        groups.setdefault(_group_key(c), []).append(c)
    return tuple(tuple(v) for v in groups.values())


def ego_pivot_xy(spec: GridSpec) -> tuple[float, float]:
    """The ego origin in OpenCV pixel coordinates (x = col, y = row; pixel centres at integers)."""
    return spec.side_m / spec.resolution_m - 0.5, spec.ahead_m / spec.resolution_m - 0.5


def rotate_about_ego(
    grid: Float32Array, mask: np.ndarray, spec: GridSpec, angle_deg: float, channels: Sequence[str] = ()
) -> tuple[Float32Array, np.ndarray]:
    """Rotate (C, H, W) inputs and the (H, W) mask by ``angle_deg`` about the ego origin (see module doc).

    ``channels`` names the input channels; without names every channel is resampled alike with fill 0.
    """
    h, w = mask.shape
    mat = cv2.getRotationMatrix2D(ego_pivot_xy(spec), float(angle_deg), 1.0)
    index = {name: i for i, name in enumerate(channels)}
    out = np.empty_like(grid)
    for c in range(grid.shape[0]):
        fill = UNOBSERVED.get(channels[c], 0.0) if c < len(channels) and grid[c].any() else 0.0
        out[c] = cv2.warpAffine(
            grid[c], mat, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=fill
        )
    if "traffic_cos" in index and "traffic_sin" in index:  # direction vectors turn with the scene
        ic, is_ = index["traffic_cos"], index["traffic_sin"]
        ca, sa = np.float32(np.cos(np.radians(angle_deg))), np.float32(np.sin(np.radians(angle_deg)))
        cos_r, sin_r = out[ic].copy(), out[is_].copy()
        out[ic] = cos_r * ca - sin_r * sa
        out[is_] = cos_r * sa + sin_r * ca
    m = cv2.warpAffine(
        np.ascontiguousarray(mask, dtype=np.uint8),
        mat,
        (w, h),
        flags=cv2.INTER_NEAREST,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=0,
    )
    return out, m


def drop_channel_groups(
    grid: Float32Array, channels: Sequence[str], groups: Sequence[Sequence[str]], drop: Sequence[bool]
) -> Float32Array:
    """Zero every channel of the groups flagged in ``drop`` (validity flags included)."""
    out = grid.copy()
    index = {c: i for i, c in enumerate(channels)}
    for group, d in zip(groups, drop, strict=True):
        if d:
            for c in group:
                if c in index:
                    out[index[c]] = 0.0
    return out


def augment_sample(
    grid: Float32Array,
    mask: np.ndarray,
    spec: GridSpec,
    channels: Sequence[str],
    cfg: AugmentConfig,
    rng: np.random.Generator,
) -> tuple[Float32Array, np.ndarray]:
    """One random draw: maybe a rotation about the ego, then channel-group dropout."""
    x, m = grid, mask
    if cfg.rotate_prob > 0 and rng.random() < cfg.rotate_prob:
        angle = float(rng.uniform(-cfg.max_rotate_deg, cfg.max_rotate_deg))
        x, m = rotate_about_ego(x, m, spec, angle, channels)
    if cfg.channel_dropout_p > 0:
        groups = cfg.groups if cfg.groups is not None else default_channel_groups(channels)
        drop = list(rng.random(len(groups)) < cfg.channel_dropout_p)
        if any(drop):
            x = drop_channel_groups(x, channels, groups, drop)
    return x, m


def crop_window(
    mask: np.ndarray, crop_hw: tuple[int, int], rng: np.random.Generator, fg_prob: float = 0.5
) -> tuple[int, int]:
    """Top-left (row, col) of a crop: centred on a random foreground pixel with ``fg_prob``, else uniform."""
    h, w = mask.shape
    ch, cw = crop_hw
    fg = np.flatnonzero(mask)
    if fg.size and rng.random() < fg_prob:
        k = int(fg[rng.integers(fg.size)])
        r, c = divmod(k, w)
        r0 = int(np.clip(r - ch // 2 + rng.integers(-ch // 4, ch // 4 + 1), 0, h - ch))
        c0 = int(np.clip(c - cw // 2 + rng.integers(-cw // 4, cw // 4 + 1), 0, w - cw))
        return r0, c0
    return int(rng.integers(0, h - ch + 1)), int(rng.integers(0, w - cw + 1))
