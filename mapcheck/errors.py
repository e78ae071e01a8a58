"""The MapcheckError hierarchy.

Every error carries what went wrong, where (a file, an element id) and what to do; the CLI prints it as one
line ``mapcheck: error: ...`` with exit code 2 (bad input or usage) or 1 (a failed run). Each subclass also
inherits the matching built-in so library users can catch ``ValueError`` or ``FileNotFoundError`` as usual.
"""

from __future__ import annotations


class MapcheckError(Exception):
    """Base of all mapcheck errors; ``exit_code`` is what the CLI returns."""

    exit_code: int = 2

    def __init__(self, what: str, where: str | None = None, hint: str | None = None) -> None:
        self.what = what
        self.where = where
        self.hint = hint
        super().__init__(self.message)

    @property
    def message(self) -> str:
        """The one-line message: what, where, what to do."""
        parts = [self.what]
        if self.where:
            parts.append(str(self.where))
        if self.hint:
            parts.append(self.hint)
        return ", ".join(parts)


class InputError(MapcheckError, ValueError):
    """An input file or argument is malformed."""


class InputNotFoundError(MapcheckError, FileNotFoundError):
    """An input path does not exist."""


class MapError(InputError):
    """An HD map cannot be read or is inconsistent."""


class LogError(InputError):
    """A drive log cannot be read, lacks topics, or has broken data."""


class ConfigError(InputError):
    """The configuration is invalid."""


class ModelError(InputError):
    """A checkpoint is unreadable or does not fit the grid/channels asked for."""


class GeoError(InputError):
    """A coordinate frame or projection is missing or invalid."""


class RunError(MapcheckError, RuntimeError):
    """A run failed for a reason other than bad input."""

    exit_code = 1
