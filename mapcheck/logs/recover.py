"""Salvage readers for truncated or damaged ROS 1 bags and MCAP files.

rosbags needs a bag's index (ROS 1) or summary (MCAP), which a truncated file lacks. These readers scan the file
front to back instead, yield every complete message they find (chunk by chunk, sorted by log time inside a
chunk), and record where and why the scan stopped in ``broke_at`` / ``reason``. An MCAP chunk whose
``uncompressed_crc`` (when set) does not match its records is skipped and listed in ``bad_chunks``.
"""

from __future__ import annotations

import bz2
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore
from rosbags.typesys.msg import normalize_msgtype

ROS1_MAGIC = b"#ROSBAG V2.0\n"
MCAP_MAGIC = b"\x89MCAP0\r\n"
SQLITE_MAGIC = b"SQLite format 3\x00"


class _BrokenError(Exception):
    """The scan reached damaged or missing bytes."""


@dataclass
class RawRecord:
    """One salvaged message: log time, topic, serialized bytes."""

    log_ns: int
    topic: str
    msgtype: str
    data: bytes


@dataclass
class BadChunk:
    """An MCAP chunk whose records do not match its CRC: where it is, its log-time span, messages in it."""

    offset: int
    start_ns: int
    end_ns: int
    messages: int


@dataclass
class ScanResult:
    """What a salvage scan found."""

    topics: dict[str, str] = field(default_factory=dict)  # topic -> msgtype
    counts: dict[str, int] = field(default_factory=dict)
    broke_at: int | None = None  # byte offset where reading stopped (None: reached a clean end)
    reason: str = ""
    size: int = 0
    bad_chunks: list[BadChunk] = field(default_factory=list)  # skipped: CRC mismatch


def mcap_decompress(compression: str, data: bytes) -> bytes:
    """The records of an MCAP chunk from its stored bytes ("" | zstd | lz4)."""
    if compression == "zstd":
        try:
            from compression import zstd  # type: ignore[import-not-found]
        except ImportError:
            from backports import zstd
        return bytes(zstd.decompress(data))
    if compression == "lz4":
        from lz4.frame import decompress  # type: ignore[import-untyped]

        return bytes(decompress(data))
    if compression:
        raise _BrokenError(f"unknown chunk compression {compression!r}")
    return data


def mcap_chunk_crc(body: bytes) -> tuple[int, int]:
    """(stored uncompressed_crc, crc32 of the decompressed records) of an MCAP Chunk record's body."""
    (stored,) = struct.unpack_from("<I", body, 24)
    comp, pos = _mcap_str(body, 28)
    (size,) = struct.unpack_from("<Q", body, pos)
    return stored, zlib.crc32(mcap_decompress(comp, body[pos + 8 : pos + 8 + size]))


def _read(src: BinaryIO, n: int) -> bytes:
    data = src.read(n)
    if len(data) != n:
        raise _BrokenError(f"needed {n} bytes, file ends after {len(data)}")
    return data


def _ros1_header(buf: bytes) -> dict[str, bytes]:
    out: dict[str, bytes] = {}
    pos = 0
    while pos < len(buf):
        if pos + 4 > len(buf):
            raise _BrokenError("header field size cut off")
        (size,) = struct.unpack_from("<I", buf, pos)
        pos += 4
        if pos + size > len(buf):
            raise _BrokenError("header field longer than header")
        name, sep, value = buf[pos : pos + size].partition(b"=")
        if not sep:
            raise _BrokenError("header field without '='")
        out[name.decode(errors="replace")] = value
        pos += size
    return out


def _ros1_record(src: BinaryIO, partial: bool = False) -> tuple[dict[str, bytes], bytes] | None:
    head = src.read(4)
    if not head:
        return None
    if len(head) != 4:
        raise _BrokenError("record header length cut off")
    (hlen,) = struct.unpack("<I", head)
    header = _ros1_header(_read(src, hlen))
    (dlen,) = struct.unpack("<I", _read(src, 4))
    if partial:  # return what there is; the caller checks "_dlen"
        header["_dlen"] = struct.pack("<I", dlen)
        return header, src.read(dlen)
    return header, _read(src, dlen)


class Ros1Salvage:
    """Front-to-back reader of a ROS 1 bag that needs no index."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.store: Any = get_typestore(Stores.EMPTY)
        self._conns: dict[int, tuple[str, str]] = {}
        self._types: dict[str, Any] = {}
        self.result = ScanResult(size=path.stat().st_size)

    def _connection(self, header: dict[str, bytes], data: bytes) -> None:
        conn = struct.unpack("<I", header["conn"])[0]
        if conn in self._conns:
            return
        inner = _ros1_header(data)
        topic = header.get("topic", inner.get("topic", b"")).decode()
        msgtype = normalize_msgtype(inner["type"].decode())
        self._conns[conn] = (topic, msgtype)
        msgdef = inner.get("message_definition", b"").decode()
        if msgtype not in self._types and msgdef:
            try:
                self._types.update(get_types_from_msg(msgdef, msgtype))
                self.store = get_typestore(Stores.EMPTY)
                self.store.register(self._types)
            except Exception:  # noqa: BLE001 - a bad definition only makes that topic unreadable
                pass

    def _inner(self, blob: bytes, tolerant: bool = False) -> Iterator[RawRecord]:
        from io import BytesIO

        bio = BytesIO(blob)
        out: list[RawRecord] = []
        while True:
            try:
                rec = _ros1_record(bio)
            except (_BrokenError, struct.error, KeyError):
                if not tolerant:
                    raise
                break
            if rec is None:
                break
            header, data = rec
            op = header.get("op", b"\x00")[0]
            if op == 7:
                self._connection(header, data)
            elif op == 2:
                conn = struct.unpack("<I", header["conn"])[0]
                sec, nsec = struct.unpack("<II", header["time"])
                if conn in self._conns:
                    topic, msgtype = self._conns[conn]
                    out.append(RawRecord(sec * 1_000_000_000 + nsec, topic, msgtype, data))
        out.sort(key=lambda r: r.log_ns)
        yield from out

    def messages(self) -> Iterator[RawRecord]:
        """Every complete message, in file order (time order inside each chunk)."""
        res = self.result
        with self.path.open("rb") as src:
            if src.read(len(ROS1_MAGIC)) != ROS1_MAGIC:
                res.broke_at, res.reason = 0, "not a ROS 1 bag (bad magic)"
                return
            while True:
                pos = src.tell()
                try:
                    rec = _ros1_record(src, partial=True)
                    if rec is None:
                        return
                    header, data = rec
                    cut = len(data) < struct.unpack("<I", header.pop("_dlen"))[0]
                    op = header.get("op", b"\x00")[0]
                    if op == 7:
                        self._connection(header, data)
                    elif op == 5:
                        comp = header.get("compression", b"none").decode()
                        if cut and comp != "none":
                            raise _BrokenError(f"compressed chunk cut off after {len(data)} bytes")
                        if comp == "bz2":
                            data = bz2.decompress(data)
                        elif comp == "lz4":
                            from lz4.frame import decompress

                            data = decompress(data)
                        elif comp != "none":
                            raise _BrokenError(f"unknown chunk compression {comp!r}")
                        records = list(self._inner(data, tolerant=cut))
                    elif cut:
                        raise _BrokenError("record cut off")
                    elif op == 2:
                        records = list(self._inner(_reframe(header, data)))
                    else:
                        records = []
                    for r in records:
                        res.topics[r.topic] = r.msgtype
                        res.counts[r.topic] = res.counts.get(r.topic, 0) + 1
                    yield from records
                    if cut:
                        raise _BrokenError(f"chunk at byte {pos} cut off; its complete messages were used")
                except (_BrokenError, KeyError, struct.error, ValueError, OSError, EOFError) as exc:
                    res.broke_at, res.reason = pos, str(exc) or type(exc).__name__
                    return


def _reframe(header: dict[str, bytes], data: bytes) -> bytes:
    """Re-serialize one top-level record so ``_inner`` can parse it (messages outside chunks are rare)."""
    hb = b"".join(struct.pack("<I", len(k) + 1 + len(v)) + k.encode() + b"=" + v for k, v in header.items())
    return struct.pack("<I", len(hb)) + hb + struct.pack("<I", len(data)) + data


def _mcap_str(buf: bytes, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    return buf[pos + 4 : pos + 4 + n].decode(), pos + 4 + n


class McapSalvage:
    """Front-to-back reader of an MCAP file that needs no summary section."""

    def __init__(self, path: Path, default_store: Any) -> None:
        self.path = path
        self.default_store = default_store
        self.store: Any = get_typestore(Stores.EMPTY)
        self._types: dict[str, Any] = dict(default_store.fielddefs)
        self._schemas: dict[int, str] = {}
        self._channels: dict[int, tuple[str, str]] = {}
        self.result = ScanResult(size=path.stat().st_size)
        self._at = 0  # file offset of the top-level record being read

    def _schema(self, buf: bytes) -> None:
        (sid,) = struct.unpack_from("<H", buf, 0)
        name, pos = _mcap_str(buf, 2)
        encoding, pos = _mcap_str(buf, pos)
        (n,) = struct.unpack_from("<I", buf, pos)
        text = buf[pos + 4 : pos + 4 + n].decode()
        self._schemas[sid] = name
        try:
            if encoding == "ros2msg":
                for i, part in enumerate(text.split("=" * 80 + "\n")):
                    if i == 0:
                        self._types.update(get_types_from_msg(part, name))
                    elif part.startswith("MSG: "):
                        sub, body = part.split("\n", 1)
                        self._types.update(get_types_from_msg(body, normalize_msgtype(sub[5:].strip())))
            elif encoding == "ros2idl":
                self._types.update(get_types_from_idl(text))
            self.store = get_typestore(Stores.EMPTY)
            self.store.register(self._types)
        except Exception:  # noqa: BLE001 - a bad schema only makes that topic unreadable
            pass

    def _records(self, blob: bytes, chunked: bool, tolerant: bool = False) -> Iterator[RawRecord]:
        pos = 0
        out: list[RawRecord] = []
        while pos + 9 <= len(blob):
            op = blob[pos]
            (n,) = struct.unpack_from("<Q", blob, pos + 1)
            body = blob[pos + 9 : pos + 9 + n]
            if len(body) != n:
                if tolerant:
                    break
                raise _BrokenError("record cut off")
            pos += 9 + n
            if op == 0x03:
                self._schema(body)
            elif op == 0x04:
                cid, sid = struct.unpack_from("<HH", body, 0)
                topic, _ = _mcap_str(body, 4)
                self._channels[cid] = (topic, self._schemas.get(sid, ""))
            elif op == 0x05:
                cid, _seq, log_ns = struct.unpack_from("<HIQ", body, 0)
                if cid in self._channels:
                    topic, msgtype = self._channels[cid]
                    out.append(RawRecord(int(log_ns), topic, msgtype, bytes(body[22:])))
            elif op == 0x06 and not chunked:
                start = 8 + 8 + 8 + 4
                comp, p2 = _mcap_str(body, start)
                (size,) = struct.unpack_from("<Q", body, p2)
                data = mcap_decompress(comp, body[p2 + 8 : p2 + 8 + size])
                (crc,) = struct.unpack_from("<I", body, 24)
                if crc and zlib.crc32(data) != crc:
                    self._bad_chunk(body, data)
                    continue
                yield from self._records(data, True)
            elif op == 0x02 and not chunked:
                return
        if chunked:
            out.sort(key=lambda r: r.log_ns)
        yield from out

    def _bad_chunk(self, body: bytes, data: bytes) -> None:
        """Note a chunk that fails its CRC; its schemas and channels are kept (later chunks use them)."""
        start_ns, end_ns = struct.unpack_from("<QQ", body, 0)
        try:
            n = sum(1 for _ in self._records(data, True, tolerant=True))
        except (struct.error, ValueError, UnicodeDecodeError, _BrokenError):
            n = 0
        self.result.bad_chunks.append(BadChunk(self._at, int(start_ns), int(end_ns), n))

    def messages(self) -> Iterator[RawRecord]:
        """Every complete message, in file order (time order inside each chunk)."""
        res = self.result
        with self.path.open("rb") as src:
            if src.read(8) != MCAP_MAGIC:
                res.broke_at, res.reason = 0, "not an MCAP file (bad magic)"
                return
            while True:
                pos = self._at = src.tell()
                try:
                    head = src.read(9)
                    if not head:
                        return
                    if len(head) != 9:
                        raise _BrokenError("record header cut off")
                    (n,) = struct.unpack_from("<Q", head, 1)
                    if head[0] == 0x02:  # footer: clean end
                        return
                    body = src.read(n)
                    cut = len(body) < n
                    if cut and head[0] == 0x06 and len(body) > 32:  # an uncompressed chunk cut off: salvage it
                        comp, p2 = _mcap_str(body, 28)
                        if comp:
                            raise _BrokenError(f"compressed chunk cut off after {len(body)} bytes")
                        records = self._records(body[p2 + 8 :], True, tolerant=True)
                    elif cut:
                        raise _BrokenError(f"record cut off: needed {n} bytes, file ends after {len(body)}")
                    else:
                        records = self._records(head + body, False)
                    for r in records:
                        res.topics[r.topic] = r.msgtype
                        res.counts[r.topic] = res.counts.get(r.topic, 0) + 1
                        yield r
                    if cut:
                        raise _BrokenError(f"chunk at byte {pos} cut off after {len(body)} of {n} bytes; "
                                           "its complete messages were used")
                except (_BrokenError, struct.error, ValueError, UnicodeDecodeError, OSError) as exc:
                    res.broke_at, res.reason = pos, str(exc) or type(exc).__name__
                    return
