"""Log inputs: a file, a rosbag2 folder, or split files replayed as one; globs and ``@file`` lists."""

from __future__ import annotations

import hashlib
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from mapcheck.errors import InputError, InputNotFoundError
from mapcheck.validate.digest import file_sha256

_JOIN = re.compile(r"(?<!\\)\+")  # a "+" that is not escaped as "\+"


@dataclass(frozen=True)
class LogInput:
    """One log: a file, a rosbag2 folder, or several split files replayed as one."""

    paths: tuple[Path, ...]

    @property
    def name(self) -> str:
        """Display name (the first file's name, + count of splits)."""
        extra = f" (+{len(self.paths) - 1})" if len(self.paths) > 1 else ""
        return f"{self.paths[0].name}{extra}"

    def specs(self) -> list[str]:
        """The parts as strings, as a worker task receives them (``from_specs`` reads them back)."""
        return [str(p) for p in self.paths]

    @classmethod
    def from_specs(cls, specs: Sequence[str]) -> LogInput:
        """The log of ``specs()`` (on a worker)."""
        return cls(tuple(Path(s) for s in specs))

    def sha256(self) -> str:
        """Hash over all parts, read once per LogInput (the store key and the result both need it)."""
        memo = self.__dict__.get("_sha256")
        if memo is None:
            memo = hashlib.sha256("".join(file_sha256(p) for p in self.paths).encode()).hexdigest()
            object.__setattr__(self, "_sha256", memo)  # frozen: a memo, not a field (eq and hash ignore it)
        return str(memo)


def _split_spec(spec: str) -> list[str]:
    r"""``a+b`` -> ``["a", "b"]``; ``\+`` is a literal plus (``x\+y`` -> ``["x+y"]``)."""
    return [part.replace("\\+", "+") for part in _JOIN.split(spec)]


def _glob(part: str) -> list[Path]:
    p = Path(part)
    if not p.is_absolute():
        return sorted(Path().glob(part))
    return sorted(Path(p.anchor).glob(str(p.relative_to(p.anchor))))


def _local_url(spec: str) -> str:
    """``file://`` URLs as paths; other URL schemes are refused with what to do."""
    if spec.startswith("file://"):
        return spec.removeprefix("file://")
    raise InputError(
        f"log URL {spec!r}: only local paths and file:// URLs are read",
        hint="copy or mount the logs where validate and its workers can read them",
    )


def expand_logs(specs: Sequence[str]) -> list[LogInput]:
    r"""Paths, globs, or ``@file`` lists of paths -> logs.

    A path with ``+`` joins split files into one log (``a.mcap+b.mcap``), unless the path exists as given: then
    it is one file or folder, ``+`` and all. ``\+`` is a literal plus (``run\+1.mcap``, ``p\+*.mcap``).
    """
    out: list[LogInput] = []
    for spec in specs:
        if "://" in spec:
            spec = _local_url(spec)
        if spec.startswith("@"):
            listing = Path(spec[1:])
            if not listing.is_file():
                raise InputNotFoundError(f"log list not found: {listing}", hint="pass @FILE with one log per line")
            out += expand_logs([ln.strip() for ln in listing.read_text().splitlines() if ln.strip() and ln[0] != "#"])
            continue
        if "+" in spec and Path(spec).exists():  # a name with a plus in it, not split files
            out.append(LogInput((Path(spec),)))
            continue
        parts = _split_spec(spec)
        paths: list[Path] = []
        for part in parts:
            if any(ch in part for ch in "*?["):
                matches = _glob(part)
                if not matches:
                    raise InputNotFoundError(f"no log matches {part!r}", hint="check the glob")
                if len(parts) == 1:
                    out += [LogInput((m,)) for m in matches]
                    continue
                paths += matches
            else:
                p = Path(part)
                if not p.exists():
                    joined = f" (from {spec!r}: '+' joins split files; write \\+ for a literal plus)" \
                        if len(parts) > 1 else ""
                    raise InputNotFoundError(f"log not found: {p}{joined}", hint="check the LOG path")
                paths.append(p)
        if paths:
            out.append(LogInput(tuple(paths)))
    seen: set[tuple[Path, ...]] = set()
    uniq = []
    for lg in out:
        if lg.paths not in seen:
            seen.add(lg.paths)
            uniq.append(lg)
    return uniq
