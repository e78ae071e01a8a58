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

from mapcheck.config import Config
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
                f"{self.suggest(self.ahead_m + self.behind_m):.2f} m long and "
                f"{self.suggest(2 * self.side_m):.2f} m wide",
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
            cv2.polylines(
                mask, [pts.reshape(-1, 1, 2)], False, 1, thickness=thickness, lineType=cv2.LINE_8, shift=shift
            )
        return mask

    @property
    def crop_center_ego(self) -> FloatArray:
        """(2,) ego x, y of the grid's centre (ahead of the ego when ``ahead_m > behind_m``)."""
        return np.asarray(self.cell_to_ego(np.array([[self.height / 2, self.width / 2]]))[0], dtype=np.float64)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> GridSpec:
        """Inverse of ``to_dict``."""
        return cls(**{k: data[k] for k in ("resolution_m", "ahead_m", "behind_m", "side_m", "multiple") if k in data})


@dataclass(frozen=True)
class WorldGrid:
    """A square, map-aligned, rolling grid of ``size`` x ``size`` cells (the fusion accumulator's geometry).

    Global cell (i, j) covers map x in [i res, (i+1) res) and y in [j res, (j+1) res). The array holds global
    cells ``origin_i .. origin_i + size - 1`` (columns, along map x) and ``origin_j ..`` (rows, along map y):
    ``array[row, col]`` is global cell (origin_i + col, origin_j + row). ``corner_m`` is the map x, y of the
    array's (0, 0) corner; "local" coordinates are map x, y minus ``corner_m`` (kept small for float32).
    Continuous (row, col) put cell centres at integer + 0.5, like GridSpec; ``pixel_T_map`` gives OpenCV pixel
    coordinates (x = col, y = row, centres at integers).
    """

    resolution_m: float
    size: int
    origin_i: int = 0
    origin_j: int = 0

    def __post_init__(self) -> None:
        if not math.isfinite(self.resolution_m) or self.resolution_m <= 0 or self.size <= 0:
            raise ConfigError(f"invalid world grid: resolution {self.resolution_m} m, size {self.size}")

    @classmethod
    def covering(cls, spec: GridSpec, recentre_m: float, margin_m: float = 2.0) -> WorldGrid:
        """The smallest grid (multiple of 32 cells) holding the crop if its centre is within ``recentre_m`` (per axis).

        The crop, rotated any way, reaches at most its half-diagonal from its centre along either map axis.
        """
        reach = math.hypot(0.5 * (spec.ahead_m + spec.behind_m), spec.side_m) + recentre_m + margin_m
        cells = math.ceil(2 * reach / spec.resolution_m / 32) * 32
        return cls(spec.resolution_m, cells)

    @property
    def corner_m(self) -> FloatArray:
        """(2,) map x, y of the array's (0, 0) corner."""
        return np.array([self.origin_i * self.resolution_m, self.origin_j * self.resolution_m])

    @property
    def center_m(self) -> FloatArray:
        """(2,) map x, y of the array's centre."""
        return self.corner_m + 0.5 * self.size * self.resolution_m

    def centred_on(self, xy_map: FloatArray) -> WorldGrid:
        """The same grid shifted by whole cells so that ``xy_map`` lies in its central cell."""
        i = math.floor(float(xy_map[0]) / self.resolution_m) - self.size // 2
        j = math.floor(float(xy_map[1]) / self.resolution_m) - self.size // 2
        return WorldGrid(self.resolution_m, self.size, i, j)

    def offset_m(self, xy_map: FloatArray) -> float:
        """Largest per-axis distance (m) of ``xy_map`` from the grid centre."""
        d = np.asarray(xy_map, dtype=np.float64)[:2] - self.center_m
        return float(np.max(np.abs(d)))

    def map_to_cell(self, xy_map: FloatArray) -> FloatArray:
        """(N, 2) map x, y -> (N, 2) continuous (row, col)."""
        p = np.asarray(xy_map, dtype=np.float64).reshape(-1, 2) - self.corner_m
        return np.column_stack([p[:, 1] / self.resolution_m, p[:, 0] / self.resolution_m])

    def cell_to_map(self, rc: FloatArray) -> FloatArray:
        """(N, 2) continuous (row, col) -> (N, 2) map x, y."""
        q = np.asarray(rc, dtype=np.float64).reshape(-1, 2)
        return np.column_stack([q[:, 1] * self.resolution_m, q[:, 0] * self.resolution_m]) + self.corner_m

    def local_to_index(self, x_local: np.ndarray, y_local: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Integer (rows, cols, inside) of local coordinates (map minus ``corner_m``; float32 is fine)."""
        inv = np.float32(1.0 / self.resolution_m)
        cols = np.floor(x_local * inv).astype(np.int32)
        rows = np.floor(y_local * inv).astype(np.int32)
        n = np.uint32(self.size)
        inside = (cols.view(np.uint32) < n) & (rows.view(np.uint32) < n)  # negatives wrap to huge values
        return rows, cols, inside

    def pixel_T_map(self) -> FloatArray:
        """3x3 affine: map x, y -> OpenCV pixel (x = col, y = row) with cell centres at integers."""
        s = 1.0 / self.resolution_m
        c = self.corner_m
        return np.array([[s, 0.0, -c[0] * s - 0.5], [0.0, s, -c[1] * s - 0.5], [0.0, 0.0, 1.0]])


GEOMETRY_KEYS = ("resolution_m", "ahead_m", "behind_m", "side_m")


def grid_spec_for(config: Config | None, checkpoint_spec: GridSpec | None = None) -> GridSpec:
    """The grid of a run: the checkpoint's where one is used, else the config's ``[grid]`` geometry.

    The one rule every command applies. A config that sets a ``[grid]`` geometry key the checkpoint does not
    share is a ConfigError: the network only reads grids of the geometry it was trained on.
    """
    if checkpoint_spec is None:
        if config is None:
            return GridSpec()
        return GridSpec(
            resolution_m=float(config.get("grid", "resolution_m")),
            ahead_m=float(config.get("grid", "ahead_m")),
            behind_m=float(config.get("grid", "behind_m")),
            side_m=float(config.get("grid", "side_m")),
        )
    if config is not None:
        clash = [
            f"{k} = {config.get('grid', k)} (checkpoint: {getattr(checkpoint_spec, k)})"
            for k in GEOMETRY_KEYS
            if ("grid", k) in config.explicit and float(config.get("grid", k)) != float(getattr(checkpoint_spec, k))
        ]
        if clash:
            raise ConfigError(
                f"config [grid] {', '.join(clash)} differs from the checkpoint's grid",
                where=config.source,
                hint="remove the [grid] geometry keys or use a checkpoint trained on that grid",
            )
    return checkpoint_spec
