"""Fault 5: a bit flip inside an MCAP chunk is caught by the chunk CRC; that chunk's messages are skipped."""

from __future__ import annotations

import struct
from pathlib import Path

from mapcheck.logs.replay import open_log
from tests.logs.helpers import sweep, write_log

N = 10


def _chunks(path: Path) -> list[tuple[int, int, int]]:
    """(offset, body length, uncompressed_crc) of each Chunk record, walking the records to the footer."""
    b = path.read_bytes()
    pos, out = 8, []
    while pos + 9 <= len(b) and b[pos] != 0x02:
        (n,) = struct.unpack_from("<Q", b, pos + 1)
        if b[pos] == 0x06:
            out.append((pos, n, struct.unpack_from("<I", b, pos + 9 + 24)[0]))
        pos += 9 + n
    return out


def _log(tmp_path: Path) -> Path:
    # 20k-point sweeps (400 kB each) fill rosbags' 1 MiB chunks after a few sweeps: several chunks
    return write_log(tmp_path / "a.mcap", n=N, sweep_fn=lambda t, k: sweep(t, n=20_000, seed=k))


def _flip(path: Path, chunk: tuple[int, int, int]) -> None:
    data = bytearray(path.read_bytes())
    pos, n, _ = chunk
    data[pos + 9 + n // 2] ^= 0x10  # in the middle of the chunk's records: a point of some sweep
    path.write_bytes(bytes(data))


def test_writer_sets_chunk_crcs(tmp_path: Path) -> None:
    chunks = _chunks(_log(tmp_path))
    assert len(chunks) >= 3 and all(crc != 0 for _, _, crc in chunks)


def test_flipped_byte_is_a_crc_mismatch_and_its_chunk_is_skipped(tmp_path: Path) -> None:
    path = _log(tmp_path)
    with open_log(path) as r:
        clean = [f.stamp_ns for f in r.frames(prefetch=False)]
    assert len(clean) == N
    _flip(path, _chunks(path)[1])
    with open_log(path) as r:
        got = [f.stamp_ns for f in r.frames(prefetch=False)]
        issues = list(r.issues)
        checks = r.check()
    crc = [i for i in issues if i.kind == "crc_mismatch"]
    assert len(crc) == 1 and crc[0].severity == "warning" and "byte" in crc[0].message
    assert not [i for i in issues if i.kind == "log_truncated"]  # the chunks after the bad one are read
    assert 0 < len(got) < N and set(got) < set(clean)
    assert got[-1] == clean[-1]
    assert checks["frames"] == len(got)


def test_crc_checked_when_salvaging_a_truncated_file(tmp_path: Path) -> None:
    path = _log(tmp_path)
    chunks = _chunks(path)
    _flip(path, chunks[1])
    cut = tmp_path / "cut.mcap"
    end = chunks[2][0] + 9 + chunks[2][1]
    cut.write_bytes(path.read_bytes()[:end])  # no summary, no footer: read front to back
    with open_log(cut) as r:
        got = list(r.frames(prefetch=False))
        kinds = [i.kind for i in r.issues]
    assert "log_truncated" in kinds and kinds.count("crc_mismatch") == 1
    assert got
