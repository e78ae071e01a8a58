"""GridSpec: the vehicle-centred BEV grid and the only code that converts metres and cells.

Grid frame: row 0 is the front edge (ego x = ``ahead_m``), rows grow backwards; column 0 is the left edge
(ego y = ``+side_m``), columns grow to the right. So an image drawn from the grid has the driving direction
up. Cell (r, c) covers ego x in [ahead - (r+1) res, ahead - r res) and y in (side - (c+1) res, side - c res].
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import cv2
import numpy as np

from mapcheck.errors import ConfigError
from mapcheck.typing import FloatArray, UInt8Array


@dataclass(frozen=True)
class GridSpec:
    """A frozen grid definition: resolution and extent around the ego, in metres."""

    resolution_m: float = 0.26
    ahead_m: float = 58.24
    behind_m: float = 24.96
    side_m: float = 33.28
    multiple: int = 32

    def __post_init__(self) -> None:
        for name in ("resolution_m", "ahead_m", "behind_m", "side_m"):
            v = getattr(self, name)
            if not math.isfinite(v) or v <= 0:
                raise ConfigError(f"grid.{name} must be a positive number, got {v}")
        h, w = self._cells(self.ahead_m + self.behind_m), self._cells(2 * self.side_m)
        if h % self.multiple or w % self.multiple:
            raise ConfigError(
                f"grid of {h} x {w} cells is not divisible by {self.multiple}",
                hint=f"use extents that give multiples of {self.multiple} cells, e.g. "
                f"{self.suggest(self.ahead_m + self.behind_m):.2f} m long and {self.suggest(2 * self.side_m):.2f} m wide",
            )

    def _cells(self, length_m: float) -> int:
        n = length_m / self.resolution_m
        if abs(n - round(n)) > 1e-6:
            raise ConfigError(
                f"grid extent {length_m} m is not a whole number of {self.resolution_m} m cells",
                hint=f"use {self.suggest(length_m):.2f} m",
            )
        return int(round(n))

    def suggest(self, length_m: float) -> float:
        """The nearest extent (m) >= ``length_m`` that gives a multiple of ``multiple`` cells."""
        cells = math.ceil(length_m / self.resolution_m / self.multiple) * self.multiple
        return cells * self.resolution_m

    @property
    def height(self) -> int:
        """Rows (along ego x)."""
        return self._cells(self.ahead_m + self.behind_m)

    @property
    def width(self) -> int:
        """Columns (along ego y)."""
        return self._cells(2 * self.side_m)

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols)."""
        return self.height, self.width

    def ego_to_cell(self, xy_ego: FloatArray) -> FloatArray:
        """(N, 2) ego x, y in metres -> (N, 2) continuous (row, col); cell centres at integer + 0.5."""
        p = np.asarray(xy_ego, dtype=np.float64).reshape(-1, 2)
        row = (self.ahead_m - p[:, 0]) / self.resolution_m
        col = (self.side_m - p[:, 1]) / self.resolution_m
        return np.column_stack([row, col])

    def cell_to_ego(self, rc: FloatArray) -> FloatArray:
        """(N, 2) continuous (row, col) -> (N, 2) ego x, y in metres."""
        q = np.asarray(rc, dtype=np.float64).reshape(-1, 2)
        return np.column_stack([self.ahead_m - q[:, 0] * self.resolution_m, self.side_m - q[:, 1] * self.resolution_m])

    def ego_to_index(self, xy_ego: FloatArray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Integer (rows, cols, inside) of the cells holding each point; ``inside`` masks points in the grid."""
        rc = np.floor(self.ego_to_cell(xy_ego)).astype(np.int64)
        inside = (rc[:, 0] >= 0) & (rc[:, 0] < self.height) & (rc[:, 1] >= 0) & (rc[:, 1] < self.width)
        return rc[:, 0], rc[:, 1], inside

    def cell_centers_ego(self) -> FloatArray:
        """(H, W, 2) ego x, y of every cell centre."""
        rows = self.ahead_m - (np.arange(self.height) + 0.5) * self.resolution_m
        cols = self.side_m - (np.arange(self.width) + 0.5) * self.resolution_m
        xx, yy = np.meshgrid(rows, cols, indexing="ij")
        return np.stack([xx, yy], axis=-1)

    def contains(self, xy_ego: FloatArray) -> np.ndarray:
        """(N,) bool: the point lies inside the grid."""
        return self.ego_to_index(xy_ego)[2]

    def rasterize_lines(self, lines_ego: list[FloatArray], width_m: float | list[float] = 0.3) -> UInt8Array:
        """Draw polylines given in the ego frame ((K, 2) each) with a width in metres into an (H, W) uint8 mask."""
        mask = np.zeros(self.shape, dtype=np.uint8)
        widths = [width_m] * len(lines_ego) if isinstance(width_m, float | int) else list(width_m)
        shift = 4  # sub-pixel precision for cv2
        for line, w in zip(lines_ego, widths, strict=True):
            rc = self.ego_to_cell(np.asarray(line, dtype=np.float64))
            pts = np.round(rc[:, ::-1] * (1 << shift) - 0.5 * (1 << shift)).astype(np.int32)  # (x=col, y=row)
            thickness = max(1, int(round(float(w) / self.resolution_m)))
            cv2.polylines(mask, [pts.reshape(-1, 1, 2)], False, 1, thickness=thickness, lineType=cv2.LINE_8, shift=shift)
        return mask

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> GridSpec:
        """Inverse of ``to_dict``."""
        return cls(**{k: data[k] for k in ("resolution_m", "ahead_m", "behind_m", "side_m", "multiple") if k in data})
