"""Open the files of a (split) drive log as sources that yield raw messages in log-time order.

One source per file (or per rosbag2 folder with metadata.yaml), each through rosbags' AnyReader with mapcheck's
typestore as default (also for the types a log that defines only some of leaves out); files are recognized by
content (magic bytes), not by name. A file rosbags cannot open (a truncated ROS 1 bag or MCAP) is scanned front
to back by ``mapcheck.logs.recover`` instead; one that cannot be read at all is reported and left out, and only
when nothing is readable is it an error.

A rosbag2 folder's time span and counts come from its storage files, not from what metadata.yaml claims. An
MCAP chunk that fails its CRC stops rosbags; the file is then read on by the salvage scanner, which skips
that chunk's messages and reports it (``crc_mismatch``).
"""

from __future__ import annotations

import heapq
import os
import shutil
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rosbags.highlevel import AnyReader

from mapcheck.errors import InputNotFoundError, LogError
from mapcheck.logs.issues import IssueLog, ReplayIssue
from mapcheck.logs.msgs import typestore
from mapcheck.logs.recover import MCAP_MAGIC, ROS1_MAGIC, SQLITE_MAGIC, BadChunk, McapSalvage, Ros1Salvage

LOG_SUFFIXES: tuple[str, ...] = (".bag", ".db3", ".mcap")
_FMT_SUFFIX = {"ros1": ".bag", "sqlite3": ".db3", "mcap": ".mcap"}

RawMessage = tuple[int, str, str, Any, "Source"]  # log_ns, topic, msgtype, raw bytes, source


@dataclass
class TopicCount:
    """Message type and count of one topic in one source."""

    msgtype: str
    count: int


@dataclass
class Source:
    """One readable file or rosbag2 folder of a log."""

    path: Path
    fmt: str  # ros1 | sqlite3 | mcap | rosbag2
    topics: dict[str, TopicCount] = field(default_factory=dict)
    start_ns: int = 0
    end_ns: int = 0
    salvaged: bool = False
    reader: Any = None
    salvage: Any = None
    store: Any = None
    tmpdir: Path | None = None
    mcap_files: list[Path] = field(default_factory=list)  # the MCAP files behind it (read on past a bad CRC)
    _crc_log: IssueLog | None = None  # the issue log the chunks in _crc_done were reported to
    _crc_done: set[tuple[str, int]] = field(default_factory=set)

    def has_type(self, msgtype: str) -> bool:
        """True when this source can deserialize ``msgtype``."""
        return self.store is not None and msgtype in self.store.types

    def deserialize(self, data: Any, msgtype: str) -> Any:
        """A rosbags message object (raises on unknown types or bad bytes)."""
        if self.reader is not None:
            return self.reader.deserialize(data, msgtype)
        if self.fmt == "ros1":
            return self.store.deserialize_ros1(data, msgtype)
        return self.store.deserialize_cdr(data, msgtype)

    def messages(self, topics: set[str] | None, issues: IssueLog, start_ns: int | None = None) -> Iterator[RawMessage]:
        """Raw messages of ``topics`` (None: all) in log-time order from ``start_ns``; a read error ends the source."""
        last = self.start_ns
        n = 0
        if self.salvage is not None:
            yield from self._scan(topics, issues, start_ns, None)
            return
        conns = [c for c in self.reader.connections if topics is None or c.topic in topics]
        if not conns:
            return
        failed: Exception | None = None
        try:
            for conn, log_ns, data in self.reader.messages(connections=conns, start=start_ns):
                last, n = log_ns, n + 1
                yield log_ns, conn.topic, conn.msgtype, data, self
        except Exception as exc:  # noqa: BLE001 - any damage ends this file, the rest of the log goes on
            failed = exc
        if failed is None:
            return
        if self.mcap_files and "checksum mismatch" in str(failed).lower():
            # rosbags read every message before the bad chunk's start (time order): the scanner goes on after them
            yield from self._scan(topics, issues, start_ns, last if n else None)
            return
        issues.add(
            ReplayIssue(
                "log_truncated",
                "error",
                f"{self.path} broke after {n} messages (log time {last / 1e9:.3f} s): {one_line(failed)}; "
                "messages up to there are used",
                source=str(self.path),
                stamp_ns=last,
            )
        )

    def _scan(self, topics: set[str] | None, issues: IssueLog, start_ns: int | None,
              after_ns: int | None) -> Iterator[RawMessage]:
        """Messages read front to back by the salvage scanner (chunks failing their CRC skipped and reported)."""
        for path in self.mcap_files or [self.path]:
            scanner: Any = Ros1Salvage(path) if self.fmt == "ros1" else McapSalvage(path, typestore())
            for rec in scanner.messages():
                self._report_crc(path, scanner.result.bad_chunks, issues)
                if ((topics is None or rec.topic in topics) and (start_ns is None or rec.log_ns >= start_ns)
                        and (after_ns is None or rec.log_ns > after_ns)):
                    yield rec.log_ns, rec.topic, rec.msgtype, rec.data, self
            self._report_crc(path, scanner.result.bad_chunks, issues)
            if self.reader is None:
                self.store = scanner.store

    def _report_crc(self, path: Path, bad: list[BadChunk], issues: IssueLog) -> None:
        """One ``crc_mismatch`` issue per bad chunk and run (a run may read a file more than once)."""
        if self._crc_log is not issues:
            self._crc_log, self._crc_done = issues, set()
        for b in bad:
            if (str(path), b.offset) in self._crc_done:
                continue
            self._crc_done.add((str(path), b.offset))
            issues.add(ReplayIssue(
                "crc_mismatch", "warning", f"{path}: the chunk at byte {b.offset} (log time {b.start_ns / 1e9:.3f} "
                f"to {b.end_ns / 1e9:.3f} s) does not match its CRC; its {b.messages} messages are skipped",
                source=str(path), stamp_ns=b.start_ns))

    def close(self) -> None:
        """Release files and temp links."""
        if self.reader is not None:
            try:
                self.reader.close()
            except Exception:  # noqa: BLE001
                pass
            self.reader = None
        if self.tmpdir is not None:
            shutil.rmtree(self.tmpdir, ignore_errors=True)
            self.tmpdir = None


def one_line(exc: object) -> str:
    """An error's text on one line (YAML and other parser errors span several)."""
    return " ".join(str(exc).split())


def sniff(path: Path) -> str:
    """The format of a file by its magic bytes: ros1 | mcap | sqlite3 | unknown."""
    with path.open("rb") as f:
        head = f.read(16)
    if head.startswith(ROS1_MAGIC[:9]):
        return "ros1"
    if head.startswith(MCAP_MAGIC):
        return "mcap"
    if head.startswith(SQLITE_MAGIC):
        return "sqlite3"
    return "unknown"


def expand_paths(paths: Sequence[str | Path]) -> list[tuple[Path, str]]:
    """(path, fmt) of every file or rosbag2 folder a list of log arguments names."""
    if not paths:
        raise LogError("no log given", hint="pass one or more .bag, .db3, .mcap files or rosbag2 folders")
    out: list[tuple[Path, str]] = []
    for raw in paths:
        p = Path(raw)
        if not p.exists():
            raise InputNotFoundError(f"log not found: {p}", hint="check the path")
        if p.is_dir():
            if (p / "metadata.yaml").is_file():
                out.append((p, "rosbag2"))
                continue
            files = sorted(x for x in p.iterdir() if x.is_file() and x.suffix in LOG_SUFFIXES)
            if not files:
                raise LogError(f"folder has no metadata.yaml and no .bag/.db3/.mcap files: {p}", hint="pass a log")
            out.extend((f, sniff(f)) for f in files)
        else:
            out.append((p, sniff(p)))
    return out


def _reader_path(path: Path, fmt: str) -> tuple[Path, Path | None]:
    """Rosbags picks readers by suffix: link files with another suffix into a private temp folder."""
    if fmt == "rosbag2" or path.suffix == _FMT_SUFFIX.get(fmt):
        return path, None
    tmp = Path(tempfile.mkdtemp(prefix="mapcheck-log-"))
    link = tmp / f"{path.stem or 'log'}{_FMT_SUFFIX[fmt]}"
    os.symlink(path.resolve(), link)
    return link, tmp


def _open_one(path: Path, fmt: str, issues: IssueLog) -> Source | None:
    if fmt == "unknown":
        issues.add(ReplayIssue("unreadable_file", "error", f"{path} is not a ROS 1 bag, MCAP or sqlite3 file",
                               source=str(path)))
        return None
    link, tmp = _reader_path(path, fmt)
    try:
        reader = AnyReader([link], default_typestore=typestore())
        reader.open()
    except Exception as exc:  # noqa: BLE001 - fall back to salvage below
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
        return _salvage(path, fmt, one_line(exc), issues)
    _add_missing_types(reader)
    src = Source(path, fmt, reader=reader, store=reader.typestore, tmpdir=tmp)
    for topic, info in reader.topics.items():
        src.topics[topic] = TopicCount(info.msgtype or "?", int(info.msgcount))
    if reader.message_count:
        src.start_ns, src.end_ns = int(reader.start_time), int(reader.end_time)
    storages = [st for r in reader.readers for st in getattr(getattr(r, "storage", None), "storages", [])]
    if fmt == "rosbag2" and storages:
        _use_stored_facts(src, storages)
    if fmt == "mcap":
        src.mcap_files = [path]
    elif storages and all(type(st).__name__ == "McapReader" for st in storages) and not any(
            getattr(r, "compression_mode", None) == "message" for r in reader.readers):
        src.mcap_files = [Path(st.path) for st in storages]
    return src


def _add_missing_types(reader: Any) -> None:
    """Give a log that defines some of its types but not all (rosbags then ignores the default) mapcheck's others."""
    store = reader.typestore
    if all(c.msgtype in store.fielddefs for c in reader.connections):
        return
    store.register({k: v for k, v in typestore().fielddefs.items() if k not in store.fielddefs})


def _use_stored_facts(src: Source, storages: list[Any]) -> None:
    """Span and counts of a rosbag2 folder from its storage files' own indexes, not what metadata.yaml claims."""
    counts: dict[str, int] = {}
    for st in storages:
        for conn in st.connections:
            counts[conn.topic] = counts.get(conn.topic, 0) + int(conn.msgcount)
    for topic, tc in src.topics.items():
        tc.count = counts.get(topic, 0)
    spans = [st.metadata for st in storages if st.metadata.message_count]
    src.start_ns = min((int(m.start_time) for m in spans), default=0)
    src.end_ns = max((int(m.end_time) for m in spans), default=0)


def _salvage(path: Path, fmt: str, why: str, issues: IssueLog) -> Source | None:
    scanner: Any
    if fmt == "ros1":
        scanner = Ros1Salvage(path)
    elif fmt == "mcap":
        scanner = McapSalvage(path, typestore())
    else:
        issues.add(ReplayIssue("unreadable_file", "error", f"{path} cannot be read: {why}", source=str(path)))
        return None
    first = last = None
    for rec in scanner.messages():
        first = rec.log_ns if first is None else min(first, rec.log_ns)
        last = rec.log_ns if last is None else max(last, rec.log_ns)
    res = scanner.result
    if first is None or last is None:
        issues.add(ReplayIssue("unreadable_file", "error", f"{path} cannot be read: {why}; no complete message "
                               f"found ({res.reason or 'empty'})", source=str(path)))
        return None
    src = Source(path, fmt, salvaged=True, salvage=scanner, store=scanner.store, start_ns=first, end_ns=last + 1)
    for topic, msgtype in res.topics.items():
        src.topics[topic] = TopicCount(msgtype, res.counts.get(topic, 0))
    where = "its end" if res.broke_at is None else f"byte {res.broke_at} of {res.size} ({res.reason})"
    issues.add(ReplayIssue("log_truncated", "error",
                           f"{path} has no usable index ({why}); read front to back up to {where}: "
                           f"{sum(res.counts.values())} messages up to log time {last / 1e9:.3f} s are used",
                           source=str(path), stamp_ns=last))
    return src


def open_sources(paths: Sequence[str | Path], issues: IssueLog) -> list[Source]:
    """Open every file of a log; raises LogError only when none is readable."""
    found = expand_paths(paths)
    sources = [s for s in (_open_one(p, f, issues) for p, f in found) if s is not None]
    if not sources:
        reasons = "; ".join(i.message for i in issues.items if i.kind == "unreadable_file")
        raise LogError(f"no readable drive log ({reasons})", where=", ".join(str(p) for p, _ in found),
                       hint="pass ROS 1 .bag, rosbag2 sqlite3 .db3 or .mcap files")
    return sources


def merged_messages(sources: Sequence[Source], topics: set[str] | None, issues: IssueLog,
                    start_ns: int | None = None) -> Iterator[RawMessage]:
    """All sources' messages (of ``topics``, from log time ``start_ns``) merged by log time."""
    if topics is not None and not topics:
        return
    yield from heapq.merge(*(s.messages(topics, issues, start_ns) for s in sources), key=lambda m: m[0])
