"""Logs on object stores: fsspec URLs checked and globbed, named by an identity digest, fetched where replayed.

A log part (``LogPart``) is a local ``Path`` or, for a remote object or rosbag2 prefix, its canonical URL as a
``str`` (``s3://bucket/night/x.mcap``: the filesystem's ``unstrip_protocol`` form). ``file://`` and ``local://``
URLs are local paths. A URL's identity (``url_digest``) is read from its metadata, never its bytes: the canonical
URL, the size and the first of ETag / md5Hash / crc32c / checksum the filesystem reports (else ``fs.checksum``).
``fetched`` streams the remote parts into a private temporary folder for the replay (rosbags reads local files)
and removes it afterwards, also on error.
"""

from __future__ import annotations

import hashlib
import shutil
import tempfile
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mapcheck.errors import InputError, InputNotFoundError, LogError, MapcheckError, RunError

if TYPE_CHECKING:  # logs/ pulls in rosbags, which `--help` must not import
    from mapcheck.logs.issues import ReplayIssue

LogPart = Path | str  # a str part is always a remote URL (it has "://"); local parts are Paths
REMOTE_DIGEST = "mapcheck.remote-log/1"
FETCH_CHUNK = 8 << 20  # bytes per read while fetching
LOCAL_PROTOCOLS = ("file", "local")
_TAG_KEYS = ("ETag", "etag", "md5Hash", "crc32c", "checksum", "sha256", "md5")
_GLOB = "*?["
_CREDENTIALS = "check the URL and the credentials (docs/nightly.md, 'Logs on object stores')"


def is_url(spec: str) -> bool:
    """True for ``protocol://...``."""
    return "://" in spec


def local_url_path(spec: str) -> str | None:
    """The path of a ``file://`` / ``local://`` URL; None for any other spec."""
    protocol, sep, rest = spec.partition("://")
    return rest if sep and protocol in LOCAL_PROTOCOLS else None


def part_name(part: LogPart) -> str:
    """A part's basename: the file or folder name of a path, the last segment of a URL."""
    return part.name if isinstance(part, Path) else part.rstrip("/").rsplit("/", 1)[-1]


def _missing_package(url: str, protocol: str) -> InputError:
    from fsspec.registry import known_implementations

    impl = known_implementations.get(protocol, {})
    pkg = str(impl.get("class", "")).split(".")[0]
    if pkg and pkg != "fsspec":
        extra = " (or pip install 'mapcheck[cloud]')" if pkg in ("s3fs", "gcsfs") else ""
        hint = f"pip install {pkg}{extra}"
    else:
        hint = str(impl.get("err") or "install the fsspec implementation of this protocol")
    return InputError(f"log URL {url!r}: reading {protocol}:// needs a package that is not installed", hint=hint)


def filesystem(url: str) -> tuple[Any, str]:
    """(fsspec filesystem, path on it) of a URL; InputError for an unknown protocol or a missing package."""
    import fsspec

    if "::" in url:
        raise InputError(f"log URL {url!r}: chained fsspec URLs are not read as logs",
                         hint="pass the object's own URL (the worker fetches it to a local file)")
    protocol = url.split("://", 1)[0]
    try:
        fsspec.get_filesystem_class(protocol)
    except ValueError as exc:
        raise InputError(f"log URL {url!r}: unknown protocol {protocol!r}",
                         hint="pass a local path or an fsspec URL (s3://, gs://, file://)") from exc
    except ImportError as exc:
        raise _missing_package(url, protocol) from exc
    try:
        fs, path = fsspec.core.url_to_fs(url)
        return fs, str(path)
    except ImportError as exc:
        raise _missing_package(url, protocol) from exc
    except Exception as exc:  # noqa: BLE001 - bad options in the URL or the environment: one line, not a traceback
        raise InputError(f"log URL {url!r} cannot be opened ({_one_line(exc)})", hint=_CREDENTIALS) from exc


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _is_bag(fs: Any, path: str) -> bool:
    return bool(fs.exists(f"{path.rstrip('/')}/metadata.yaml"))


def expand_url(spec: str) -> list[str]:
    """A log URL, or a glob of them, as canonical URLs (files, and rosbag2 prefixes with a metadata.yaml).

    InputNotFoundError when nothing is there, InputError when it cannot be listed or is a folder that is no bag.
    """
    fs, path = filesystem(spec)
    try:
        fs.invalidate_cache()  # what is there now, not what this process listed before
        if any(ch in path for ch in _GLOB):
            try:
                hits = fs.glob(path, detail=True)
            except FileNotFoundError:
                hits = {}
            found = [p for p, info in sorted(hits.items()) if info.get("type") != "directory" or _is_bag(fs, p)]
            if not found:
                raise InputNotFoundError(f"no log matches {spec!r}", hint="check the glob, the URL and the credentials")
            return [str(fs.unstrip_protocol(p)) for p in found]
        try:
            info = fs.info(path)
        except FileNotFoundError as exc:
            raise InputNotFoundError(f"log not found: {spec}", hint=_CREDENTIALS) from exc
        if info.get("type") == "directory" and not _is_bag(fs, path):
            raise InputError(f"log URL {spec!r} is a folder without metadata.yaml",
                             hint="pass a log file's URL, or a rosbag2 folder's")
        return [str(fs.unstrip_protocol(path))]
    except MapcheckError:
        raise
    except Exception as exc:  # noqa: BLE001 - permissions, network, credentials: one line naming the URL
        raise InputError(f"log URL {spec!r} cannot be read ({_one_line(exc)})", hint=_CREDENTIALS) from exc


def url_exists(spec: str) -> bool:
    """True when the URL names an object or a folder (False also when it cannot be asked)."""
    try:
        fs, path = filesystem(spec)
        return bool(fs.exists(path))
    except Exception:  # noqa: BLE001 - only a yes/no for the "+" rule
        return False


def _tag(fs: Any, path: str, info: dict[str, Any]) -> str:
    """The object's version tag: ETag / md5Hash / ... from its info, else ``fs.checksum``."""
    for key in _TAG_KEYS:
        if info.get(key):
            return f"{key}={str(info[key]).strip(chr(34))}"
    return f"checksum={fs.checksum(path)}"


def url_digest(url: str) -> str:
    """The identity of a remote part, from metadata only: canonical URL, size, version tag (per file of a folder).

    RunError when the object cannot be asked about (gone, no credentials).
    """
    fs, path = filesystem(url)
    try:
        fs.invalidate_cache(path)
        info = fs.info(path)
        if info.get("type") == "directory":
            files = sorted(fs.find(path, detail=True).items())
            rows = [f"{p[len(path):].lstrip('/')}|{int(i.get('size') or 0)}|{_tag(fs, p, i)}" for p, i in files]
        else:
            rows = [f"|{int(info.get('size') or 0)}|{_tag(fs, path, info)}"]
    except Exception as exc:  # noqa: BLE001 - the run names the log and why, in one line
        raise RunError(f"cannot read the log {url} ({_one_line(exc)})", hint=_CREDENTIALS) from exc
    text = "\n".join([REMOTE_DIGEST, str(fs.unstrip_protocol(path)), *rows])
    return hashlib.sha256(text.encode()).hexdigest()


def _copy(fs: Any, src: str, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    with fs.open(src, "rb") as fh, dst.open("wb") as out:
        shutil.copyfileobj(fh, out, FETCH_CHUNK)


def fetch_part(url: str, dst: Path) -> None:
    """Stream a remote object (or every file under a rosbag2 prefix) to ``dst``; RunError when it cannot."""
    fs, path = filesystem(url)
    try:
        if fs.info(path).get("type") == "directory":
            for p in sorted(fs.find(path)):
                _copy(fs, p, dst / p[len(path):].lstrip("/"))
        else:
            _copy(fs, path, dst)
    except Exception as exc:  # noqa: BLE001 - network, credentials, a full disk: the task fails in one line
        raise RunError(f"cannot fetch the log {url} ({_one_line(exc)})", hint=_CREDENTIALS) from exc


@dataclass(frozen=True)
class Fetched:
    """A log's parts as local paths for the replay; ``labels`` maps a fetched copy's path back to its URL."""

    paths: list[Path]
    labels: dict[str, str] = field(default_factory=dict)

    def relabel(self, text: str) -> str:
        """``text`` with every fetched copy's path replaced by its URL."""
        for local, url in self.labels.items():
            text = text.replace(local, url)
        return text

    def relabel_issues(self, issues: Iterable[ReplayIssue]) -> list[ReplayIssue]:
        """Replay issues naming the URLs, not the temporary copies."""
        if not self.labels:
            return list(issues)
        return [replace(i, message=self.relabel(i.message),
                        source=None if i.source is None else self.relabel(i.source)) for i in issues]


@contextmanager
def fetched(parts: Sequence[LogPart], tmp_dir: str | Path | None = None) -> Iterator[Fetched]:
    """The parts as local files; remote ones are streamed into a temporary folder, removed afterwards.

    The folder is under ``tmp_dir`` (default the system's: TMPDIR) and goes when the block ends, also on error.
    A LogError raised in the block names the URLs, not the copies.
    """
    if all(isinstance(p, Path) for p in parts):
        yield Fetched([Path(p) for p in parts])
        return
    if tmp_dir is not None:
        Path(tmp_dir).mkdir(parents=True, exist_ok=True)
    root = Path(tempfile.mkdtemp(prefix="mapcheck-fetch-", dir=tmp_dir))
    try:
        paths: list[Path] = []
        labels: dict[str, str] = {}
        for k, part in enumerate(parts):
            if isinstance(part, Path):
                paths.append(part)
                continue
            dst = root / str(k) / (part_name(part) or "log")
            fetch_part(part, dst)
            paths.append(dst)
            labels[str(dst)] = part
        got = Fetched(paths, labels)
        try:
            yield got
        except LogError as exc:
            where = None if exc.where is None else got.relabel(exc.where)
            raise LogError(got.relabel(exc.what), where=where, hint=exc.hint) from exc
    finally:
        shutil.rmtree(root, ignore_errors=True)
