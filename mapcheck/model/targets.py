"""Training targets from the HD map (self-supervised): segmentation mask, distance map, direction map.

Numpy and scipy only (no torch), so datasets can be built and inspected without torch.

- Mask (H, W) uint8 {0, 1}: the map's stop lines in the ego frame, rasterized by ``GridSpec.rasterize_lines``
  with the line width from the map (tag ``width`` in metres) or ``DEFAULT_LINE_WIDTH_M``.
- Distance map (H, W) float32 in [0, 1] (the paper's signed distance transform): with ``d`` the Euclidean
  distance in cells from a pixel centre to the nearest foreground pixel centre (0 on the line),
  ``D = max(d_thresh - d, 0) / d_thresh``: 1 on the line, falling linearly to 0 at ``d_thresh`` cells and beyond.
- Direction map (2, H, W) float32, channels (row, col): the exact offset in cells from each pixel to its nearest
  foreground pixel (scipy's exact EDT with indices), scaled as ``off / max(dir_norm, |off|)``: the offset in
  units of ``dir_norm`` cells near the line, the unit direction farther away; norm <= 1, 0 on the line.
- Empty mask (no stop line in view): distance 0 and direction 0 everywhere.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from mapcheck.errors import InputError
from mapcheck.geo import SE3
from mapcheck.grid.spec import GridSpec
from mapcheck.typing import Float32Array, FloatArray, UInt8Array

DEFAULT_LINE_WIDTH_M = 0.3


@dataclass(frozen=True)
class TargetConfig:
    """Target parameters, in cells: ``d_thresh`` for the distance map, ``dir_norm`` for the direction map."""

    d_thresh: int = 10
    dir_norm: float = 10.0

    def __post_init__(self) -> None:
        if int(self.d_thresh) != self.d_thresh or self.d_thresh < 1:
            raise InputError(f"d_thresh must be a positive integer number of cells, got {self.d_thresh}")
        if not self.dir_norm > 0:
            raise InputError(f"dir_norm must be positive, got {self.dir_norm}")


def lines_map_to_ego(lines_map: Sequence[FloatArray], map_T_ego: SE3) -> list[FloatArray]:
    """Map-frame polylines ((K, 2) each) into the ego frame ((K, 2) each), on the ground plane."""
    ego_T_map = map_T_ego.inverse()
    out = []
    for line in lines_map:
        p = np.asarray(line, dtype=np.float64).reshape(-1, 2)
        p3 = np.column_stack([p, np.zeros(len(p))])
        out.append(ego_T_map.apply(p3)[:, :2])
    return out


def line_width_m(tags: dict[str, str] | None, default_m: float = DEFAULT_LINE_WIDTH_M) -> float:
    """The painted width of a stop line from its map tags (``width`` in metres), else ``default_m``."""
    if tags:
        try:
            w = float(tags.get("width", ""))
            if np.isfinite(w) and 0.0 < w < 5.0:
                return w
        except ValueError:
            pass
    return default_m


def stopline_mask(
    spec: GridSpec, lines_ego: Sequence[FloatArray], width_m: float | Sequence[float] = DEFAULT_LINE_WIDTH_M
) -> UInt8Array:
    """(H, W) uint8 mask of the stop lines given in the ego frame; an empty list gives an all-zero mask."""
    if not lines_ego:
        return np.zeros(spec.shape, dtype=np.uint8)
    widths: float | list[float] = float(width_m) if isinstance(width_m, float | int) else [float(w) for w in width_m]
    return spec.rasterize_lines([np.asarray(line, dtype=np.float64) for line in lines_ego], widths)


def _nearest(mask: np.ndarray) -> tuple[FloatArray, np.ndarray] | None:
    fg = np.asarray(mask) > 0
    if fg.ndim != 2:
        raise InputError(f"a mask must be (H, W), got shape {fg.shape}")
    if not fg.any():
        return None
    dist, idx = ndimage.distance_transform_edt(~fg, return_distances=True, return_indices=True)
    return np.asarray(dist, dtype=np.float64), np.asarray(idx)


def distance_map(mask: np.ndarray, d_thresh: int = 10) -> Float32Array:
    """(H, W) float32: ``max(d_thresh - d, 0) / d_thresh`` with ``d`` the distance in cells to the line."""
    got = _nearest(mask)
    if got is None:
        return np.zeros(np.shape(mask), dtype=np.float32)
    dist, _ = got
    return (np.clip(d_thresh - dist, 0.0, None) / float(d_thresh)).astype(np.float32)


def offset_map(mask: np.ndarray) -> Float32Array:
    """(2, H, W) float32: exact (row, col) offset in cells from each pixel to its nearest foreground pixel."""
    got = _nearest(mask)
    h, w = np.shape(mask)
    if got is None:
        return np.zeros((2, h, w), dtype=np.float32)
    _, idx = got
    grid = np.indices((h, w))
    return (idx - grid).astype(np.float32)


def direction_map(mask: np.ndarray, dir_norm: float = 10.0) -> Float32Array:
    """(2, H, W) float32 (row, col): ``off / max(dir_norm, |off|)`` with ``off`` the exact offset in cells."""
    off = offset_map(mask)
    norm = np.sqrt(off[0] ** 2 + off[1] ** 2)
    out: Float32Array = (off / np.maximum(norm, float(dir_norm))[None]).astype(np.float32)
    return out


def make_targets(mask: np.ndarray, cfg: TargetConfig | None = None) -> dict[str, np.ndarray]:
    """All targets of one mask: ``mask`` (H, W) uint8, ``dist`` (H, W) and ``dir`` (2, H, W) float32.

    One EDT serves both maps.
    """
    c = cfg or TargetConfig()
    m = (np.asarray(mask) > 0).astype(np.uint8)
    h, w = m.shape
    got = _nearest(m)
    if got is None:
        return {"mask": m, "dist": np.zeros((h, w), np.float32), "dir": np.zeros((2, h, w), np.float32)}
    dist, idx = got
    off = (idx - np.indices((h, w))).astype(np.float64)
    dist_map = (np.clip(c.d_thresh - dist, 0.0, None) / float(c.d_thresh)).astype(np.float32)
    dir_map = (off / np.maximum(dist, float(c.dir_norm))[None]).astype(np.float32)
    return {"mask": m, "dist": dist_map, "dir": dir_map}


def foreground_fraction(masks: Sequence[np.ndarray] | np.ndarray) -> float:
    """Fraction of foreground pixels over a set of masks (0.0 for none)."""
    total = 0
    fg = 0
    for m in masks:
        a = np.asarray(m)
        total += a.size
        fg += int(np.count_nonzero(a))
    return fg / total if total else 0.0
