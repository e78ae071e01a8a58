"""Bird's-eye-view grids: GridSpec (the only metres <-> cells conversion) and holistic grid fusion.

``from mapcheck.grid import Fuser, GridFrame, CHANNELS, fuse_log`` (imported lazily, so ``mapcheck.grid.spec``
stays light for code that only needs GridSpec).
"""

from __future__ import annotations

from typing import Any

from mapcheck.grid.spec import GridSpec, WorldGrid

__all__ = ["CHANNELS", "CHANNEL_GROUPS", "Fuser", "FusionParams", "GridFrame", "GridSpec", "WorldGrid", "fuse_log"]

_LAZY = {"CHANNELS", "CHANNEL_GROUPS", "Fuser", "FusionParams", "GridFrame", "fuse_log"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        from mapcheck.grid import fusion

        return getattr(fusion, name)
    raise AttributeError(f"module 'mapcheck.grid' has no attribute {name!r}")
