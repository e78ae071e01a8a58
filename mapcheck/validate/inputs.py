"""Log inputs: a file, a rosbag2 folder, or split files replayed as one; globs, ``@file`` lists and fsspec URLs.

A part of a log is a local ``Path`` or the canonical URL ``str`` of a remote object (``validate/remote.py``).
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from mapcheck.errors import InputNotFoundError
from mapcheck.validate.digest import file_sha256
from mapcheck.validate.remote import LogPart, expand_url, is_url, local_url_path, part_name, url_digest, url_exists

_JOIN = re.compile(r"(?<!\\)\+")  # a "+" that is not escaped as "\+"


@dataclass(frozen=True)
class LogInput:
    """One log: a file, a rosbag2 folder, or several split files replayed as one.

    ``paths`` holds local ``Path``s and, for logs on object stores, canonical URL strings (a str given without
    ``://`` becomes a Path).
    """

    paths: tuple[LogPart, ...]

    def __post_init__(self) -> None:
        parts = tuple(p if isinstance(p, Path) or is_url(p) else Path(p) for p in self.paths)
        if parts != self.paths:
            object.__setattr__(self, "paths", parts)

    @property
    def name(self) -> str:
        """Display name (the first part's basename, + count of splits)."""
        extra = f" (+{len(self.paths) - 1})" if len(self.paths) > 1 else ""
        return f"{part_name(self.paths[0])}{extra}"

    @property
    def remote(self) -> bool:
        """True when a part is a URL: the worker that replays the log fetches it."""
        return any(isinstance(p, str) for p in self.paths)

    def specs(self) -> list[str]:
        """The parts as strings, as a worker task receives them (``from_specs`` reads them back)."""
        return [str(p) for p in self.paths]

    @classmethod
    def from_specs(cls, specs: Sequence[str]) -> LogInput:
        """The log of ``specs()`` (on a worker)."""
        return cls(tuple(s if is_url(s) else Path(s) for s in specs))

    def sha256(self) -> str:
        """The log's identity, computed once per LogInput (the store key and the result both need it).

        A hash over the parts' digests: a local part's content sha256, a URL's ``remote.url_digest`` (its
        canonical URL, size and ETag or checksum, read without downloading the object).
        """
        memo = self.__dict__.get("_sha256")
        if memo is None:
            digests = (file_sha256(p) if isinstance(p, Path) else url_digest(p) for p in self.paths)
            memo = hashlib.sha256("".join(digests).encode()).hexdigest()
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


def _exists(spec: str) -> bool:
    return url_exists(spec) if is_url(spec) else Path(spec).exists()


def _one_part(spec: str) -> LogPart:
    return expand_url(spec)[0] if is_url(spec) else Path(spec)


def _part(part: str, spec: str, joined: bool) -> list[LogPart]:
    """The parts one ``+``-separated piece names: a glob's matches, one URL or one existing path."""
    part = local_url_path(part) or part
    note = f" (from {spec!r}: '+' joins split files; write \\+ for a literal plus)" if joined else ""
    if is_url(part):
        try:
            return list(expand_url(part))
        except InputNotFoundError as exc:
            raise InputNotFoundError(exc.what + note, hint=exc.hint) from exc
    if any(ch in part for ch in "*?["):
        matches = _glob(part)
        if not matches:
            raise InputNotFoundError(f"no log matches {part!r}", hint="check the glob")
        return list(matches)
    p = Path(part)
    if not p.exists():
        raise InputNotFoundError(f"log not found: {p}{note}", hint="check the LOG path")
    return [p]


def expand_logs(specs: Sequence[str]) -> list[LogInput]:
    r"""Paths, globs, fsspec URLs (and URL globs), or ``@file`` lists of them -> logs.

    A path with ``+`` joins split files into one log (``a.mcap+b.mcap``), unless the path exists as given: then
    it is one file or folder, ``+`` and all. ``\+`` is a literal plus (``run\+1.mcap``, ``p\+*.mcap``).
    ``file://`` URLs are local paths; other URLs (``s3://``, ``gs://``, ``memory://``, any installed fsspec
    protocol) stay URLs, checked here and fetched by whoever replays the log.
    """
    out: list[LogInput] = []
    for spec in specs:
        spec = local_url_path(spec) or spec
        if spec.startswith("@"):
            listing = Path(spec[1:])
            if not listing.is_file():
                raise InputNotFoundError(f"log list not found: {listing}", hint="pass @FILE with one log per line")
            out += expand_logs([ln.strip() for ln in listing.read_text().splitlines() if ln.strip() and ln[0] != "#"])
            continue
        if "+" in spec and _exists(spec):  # a name with a plus in it, not split files
            out.append(LogInput((_one_part(spec),)))
            continue
        pieces = _split_spec(spec)
        paths: list[LogPart] = []
        for piece in pieces:
            parts = _part(piece, spec, len(pieces) > 1)
            if len(pieces) == 1 and any(ch in piece for ch in "*?["):
                out += [LogInput((m,)) for m in parts]
            else:
                paths += parts
        if paths:
            out.append(LogInput(tuple(paths)))
    seen: set[tuple[LogPart, ...]] = set()
    uniq = []
    for lg in out:
        if lg.paths not in seen:
            seen.add(lg.paths)
            uniq.append(lg)
    return uniq
