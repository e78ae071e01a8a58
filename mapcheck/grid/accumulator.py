"""The world-fixed, rolling accumulator: map-aligned float32 layers around the ego, bounded in size.

The layers live on a :class:`~mapcheck.grid.spec.WorldGrid`. When the followed point (the fuser passes the
centre of the vehicle grid, ahead of the ego) drifts more than ``recentre_m`` from the grid centre, the grid is
re-centred on it by a whole-cell shift: the overlap is kept, cells that enter
are reset to each layer's fill value and cells that leave are forgotten. Memory is therefore constant however
long the drive. :meth:`WorldLayers.crop` rotates a layer into the vehicle-centred GridSpec grid.
"""

from __future__ import annotations

import cv2
import numpy as np

from mapcheck.geo import SE2
from mapcheck.grid.spec import GridSpec, WorldGrid
from mapcheck.typing import AnyArray, FloatArray


class WorldLayers:
    """Named 2-D layers sharing one rolling WorldGrid; ``layers[name]`` is a (size, size) array."""

    def __init__(self, grid: WorldGrid, fills: dict[str, tuple[float, type[np.generic]]], recentre_m: float) -> None:
        self.grid = grid
        self.recentre_m = float(recentre_m)
        self._fills = dict(fills)
        self.layers: dict[str, AnyArray] = {
            name: np.full((grid.size, grid.size), fill, dtype=dtype) for name, (fill, dtype) in fills.items()
        }
        self.n_shifts = 0
        self._spare: dict[tuple[str, type[np.generic]], AnyArray] = {}  # one buffer per dtype, reused by shifts

    @property
    def nbytes(self) -> int:
        """Memory held by the layers and the shift buffer, in bytes."""
        return sum(int(a.nbytes) for a in self.layers.values()) + sum(int(a.nbytes) for a in self._spare.values())

    def follow(self, xy_map: FloatArray) -> bool:
        """Re-centre on ``xy_map`` when it is more than ``recentre_m`` off centre; True when the grid moved."""
        if self.grid.offset_m(xy_map) <= self.recentre_m:
            return False
        new = self.grid.centred_on(xy_map)
        di, dj = new.origin_i - self.grid.origin_i, new.origin_j - self.grid.origin_j
        for name, arr in self.layers.items():
            fill = self._fills[name][0]
            if fill == 0 and not arr.any():
                continue  # an empty layer (e.g. no camera in this log) stays empty
            key = (arr.dtype.str, arr.dtype.type)
            out = self._spare.pop(key, None)
            if out is None:
                out = np.empty_like(arr)
            _shift_into(out, arr, dj, di, fill)
            self.layers[name] = out
            self._spare[key] = arr  # the old array is the next layer's target: no allocation per shift
        self.grid = new
        self.n_shifts += 1
        return True

    def reset(self, xy_map: FloatArray) -> None:
        """Forget everything and centre on ``xy_map`` (e.g. after a pose jump)."""
        self.grid = self.grid.centred_on(xy_map)
        for name, arr in self.layers.items():
            arr.fill(self._fills[name][0])

    def crop_matrix(self, spec: GridSpec, map_T_ego: SE2) -> FloatArray:
        """2x3 affine taking GridSpec pixels (x = col, y = row, centres at integers) to accumulator pixels."""
        rc = np.array([[0.5, 0.5], [0.5, 1.5], [1.5, 0.5]])  # centres of grid cells (0,0), (0,1), (1,0)
        xy_map = map_T_ego.apply(spec.cell_to_ego(rc))
        m = self.grid.pixel_T_map()
        uv = xy_map @ m[:2, :2].T + m[:2, 2]
        dst = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]], dtype=np.float32)
        return np.asarray(cv2.getAffineTransform(dst, uv.astype(np.float32)), dtype=np.float64)

    def crop(
        self, name_or_array: str | AnyArray, spec: GridSpec, matrix: FloatArray, nearest: bool = False
    ) -> AnyArray:
        """Resample one layer (or a same-shaped array) into the (H, W) vehicle grid; outside cells get the fill."""
        if isinstance(name_or_array, str):
            src, fill = self.layers[name_or_array], self._fills[name_or_array][0]
        else:
            src, fill = name_or_array, 0.0
        flags = (cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR) | cv2.WARP_INVERSE_MAP
        out = cv2.warpAffine(
            src, matrix, (spec.width, spec.height), flags=flags, borderMode=cv2.BORDER_CONSTANT, borderValue=fill
        )
        return np.asarray(out)


def _shift_into(out: AnyArray, arr: AnyArray, drow: int, dcol: int, fill: float) -> None:
    """``out[r, c] = arr[r + drow, c + dcol]`` where that exists, else ``fill`` (``out`` is a distinct buffer)."""
    n_r, n_c = arr.shape
    r0, r1 = max(0, -drow), min(n_r, n_r - drow)
    c0, c1 = max(0, -dcol), min(n_c, n_c - dcol)
    if r0 >= r1 or c0 >= c1:
        out.fill(fill)
        return
    out[r0:r1, c0:c1] = arr[r0 + drow : r1 + drow, c0 + dcol : c1 + dcol]
    out[:r0].fill(fill)
    out[r1:].fill(fill)
    out[r0:r1, :c0].fill(fill)
    out[r0:r1, c1:].fill(fill)
