"""Bird's-eye-view grids: GridSpec (the only metres <-> cells conversion) and fusion."""

from mapcheck.grid.spec import GridSpec

__all__ = ["GridSpec"]
