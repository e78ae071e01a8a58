"""Range bins of the paper's evaluation: the range of a line and the 10 m bin it counts in.

The *range* of a line is the distance from the ego origin (rear axle, ground) to the closest point of the
segment; bins are [0, 10), [10, 20), ... [40, 50) m.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from mapcheck.typing import FloatArray, IntArray

BIN_EDGES_M: tuple[float, ...] = (0.0, 10.0, 20.0, 30.0, 40.0, 50.0)


def segment_range_m(arr: FloatArray) -> FloatArray:
    """(N,) distance from the origin to the closest point of each (N, 2, 2) segment."""
    a, b = arr[:, 0], arr[:, 1]
    d = b - a
    dd = np.einsum("nk,nk->n", d, d)
    t = np.clip(np.where(dd > 0, -np.einsum("nk,nk->n", a, d) / np.where(dd > 0, dd, 1.0), 0.0), 0.0, 1.0)
    c = a + t[:, None] * d
    return np.asarray(np.hypot(c[:, 0], c[:, 1]), dtype=np.float64)


def bin_index(range_m: FloatArray, edges: Sequence[float] = BIN_EDGES_M) -> IntArray:
    """(N,) bin of each range (bins are [e_k, e_k+1)); -1 outside all bins."""
    e = np.asarray(edges, dtype=np.float64)
    idx = np.searchsorted(e, np.asarray(range_m, dtype=np.float64), side="right") - 1
    return np.where((idx >= 0) & (idx < len(e) - 1), idx, -1).astype(np.int64)


