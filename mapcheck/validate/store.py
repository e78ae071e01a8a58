"""The persistent evidence store: one GeoParquet file per (log digest, model digest, config digest).

A store is a folder or an fsspec URL (``file://``, ``s3://``, ``gs://``). Each entry is
``evidence/<log sha[:2]>/<key>.parquet``: one row per inference frame (time, ego pose, the frame's detections as
a WKB MultiLineString in the map frame with their scores, the vehicles stopped and moving), and the log's other
facts (name, digests, duration, issues, ego trace, channels supplied, map frame) in the file's ``mapcheck``
metadata. Files follow GeoParquet 1.1 (a ``geo`` metadata key), so geopandas and QGIS read them. Snapshots of
the frames go to ``snapshots/<key>/`` before the evidence file, so a present evidence file has its snapshots.

Writes are atomic and safe with many concurrent writers: a writer puts its file under a unique temporary name
and renames it into place (a single PUT on object stores); two writers of one key write the same evidence, so the
last rename wins harmlessly. A file that cannot be read or is of another shape is a miss, never an error.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

STORE_FORMAT = "mapcheck.evidence/1"
_GEO = {
    "version": "1.1.0",
    "primary_column": "geometry",
    "columns": {"geometry": {"encoding": "WKB", "geometry_types": ["MultiLineString"], "crs": None}},
}


def store_key(log_sha: str, model_sha: str, config_digest: str) -> str:
    """The key of one log's evidence under one model and config."""
    return hashlib.sha256(f"{STORE_FORMAT}|{log_sha}|{model_sha}|{config_digest}".encode()).hexdigest()[:40]


@dataclass(frozen=True)
class StoreEntry:
    """What ``mapcheck store info`` lists for one entry."""

    key: str
    log: str
    log_sha256: str
    frames: int
    duration_s: float
    start_ns: int | None
    size_bytes: int


class EvidenceStore:
    """Evidence files under a folder or an fsspec URL."""

    def __init__(self, url: str | Path) -> None:
        import fsspec

        self.url = str(url)
        self.fs, root = fsspec.core.url_to_fs(self.url)
        self.root = root.rstrip("/")
        self.local = "file" in (self.fs.protocol if isinstance(self.fs.protocol, tuple) else (self.fs.protocol,))

    def _path(self, key: str) -> str:
        return f"{self.root}/evidence/{key[:2]}/{key}.parquet"

    def snapshot_dir(self, key: str) -> str:
        """Where the entry's PNG snapshots live."""
        return f"{self.root}/snapshots/{key}"

    def has(self, key: str) -> bool:
        """True when the entry's evidence file exists."""
        return bool(self.fs.exists(self._path(key)))

    def write(self, key: str, doc: dict[str, Any], snapshots: dict[int, bytes]) -> None:
        """Store one log's evidence document (the cache's result document) and its snapshots, atomically."""
        for stamp, png in snapshots.items():
            self._put(f"{self.snapshot_dir(key)}/{stamp}.png", png)
        self._put(self._path(key), _to_parquet(key, doc))

    def read(self, key: str) -> tuple[dict[str, Any], dict[int, str]] | None:
        """(evidence document, snapshot paths by stamp) of an entry, or None when absent or unreadable."""
        path = self._path(key)
        try:
            with self.fs.open(path, "rb") as fh:
                doc = _from_parquet(fh.read())
        except (OSError, ValueError, KeyError, TypeError):
            return None
        if doc.get("key") != key:
            return None
        snaps: dict[int, str] = {}
        try:
            for p in self.fs.ls(self.snapshot_dir(key), detail=False):
                name = str(p).rsplit("/", 1)[-1]
                if name.endswith(".png") and name[:-4].isdigit():
                    snaps[int(name[:-4])] = str(p)
        except (FileNotFoundError, OSError):
            pass
        return doc, snaps

    def read_bytes(self, path: str) -> bytes:
        """The bytes of a file in the store (a snapshot)."""
        with self.fs.open(path, "rb") as fh:
            data: bytes = fh.read()
        return data

    def entries(self) -> Iterator[StoreEntry]:
        """Every readable entry, in key order."""
        try:
            files = sorted(str(p) for p in self.fs.glob(f"{self.root}/evidence/*/*.parquet"))
        except (FileNotFoundError, OSError):
            return
        for path in files:
            key = path.rsplit("/", 1)[-1][: -len(".parquet")]
            got = self.read(key)
            if got is None:
                continue
            doc = got[0]
            stamps = [int(f["stamp_ns"]) for f in doc["frames"]]
            yield StoreEntry(key, str(doc.get("log", "")), str(doc.get("sha256", "")), len(stamps),
                             float(doc.get("log_duration_s", 0.0)), min(stamps) if stamps else None,
                             int(self.fs.size(path)))

    def _put(self, path: str, data: bytes) -> None:
        parent = path.rsplit("/", 1)[0]
        if self.local:
            os.makedirs(parent, exist_ok=True)
            tmp = f"{parent}/.{uuid.uuid4().hex}.tmp"
            with open(tmp, "wb") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, path)
        else:  # one PUT: an object store makes it visible whole or not at all
            self.fs.makedirs(parent, exist_ok=True)
            self.fs.pipe_file(path, data)


def _to_parquet(key: str, doc: dict[str, Any]) -> bytes:
    """A result document as GeoParquet bytes: frames as rows, the rest in the file metadata."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    import shapely

    frames = doc["frames"]
    geoms = [
        shapely.multilinestrings([[d[0:2], d[2:4]] for d in f["detections"]]) if f["detections"] else None
        for f in frames
    ]
    table = pa.table(
        {
            "stamp_ns": pa.array([int(f["stamp_ns"]) for f in frames], pa.int64()),
            "pose": pa.array([[float(v) for v in f["pose"]] for f in frames], pa.list_(pa.float64())),
            "scores": pa.array([[float(d[4]) for d in f["detections"]] for f in frames], pa.list_(pa.float64())),
            "stopped": pa.array([f.get("stopped", []) for f in frames], pa.list_(pa.list_(pa.float64()))),
            "moving": pa.array([f.get("moving", []) for f in frames], pa.list_(pa.list_(pa.float64()))),
            "geometry": pa.array([None if g is None else shapely.to_wkb(g) for g in geoms], pa.binary()),
        }
    )
    rest = {k: v for k, v in doc.items() if k != "frames"}
    meta = {b"geo": json.dumps(_GEO).encode(), b"mapcheck": json.dumps({**rest, "key": key,
                                                                        "format": STORE_FORMAT}).encode()}
    table = table.replace_schema_metadata(meta)
    buf = io.BytesIO()
    pq.write_table(table, buf, compression="zstd")
    return buf.getvalue()


def _from_parquet(data: bytes) -> dict[str, Any]:
    """The result document of GeoParquet bytes written by ``_to_parquet``; ValueError when of another shape."""
    import pyarrow.parquet as pq
    import shapely

    table = pq.read_table(io.BytesIO(data))
    meta = json.loads((table.schema.metadata or {})[b"mapcheck"])
    if not isinstance(meta, dict) or meta.get("format") != STORE_FORMAT:
        raise ValueError("not a mapcheck evidence file")
    cols = table.to_pydict()
    frames = []
    for k in range(table.num_rows):
        wkb = cols["geometry"][k]
        lines = [] if wkb is None else [shapely.get_coordinates(g).tolist() for g in shapely.from_wkb(wkb).geoms]
        scores = cols["scores"][k]
        if len(lines) != len(scores):
            raise ValueError("detections and scores disagree")
        frames.append({
            "stamp_ns": cols["stamp_ns"][k],
            "pose": cols["pose"][k],
            "detections": [[*ln[0], *ln[-1], s] for ln, s in zip(lines, scores, strict=True)],
            "stopped": cols["stopped"][k],
            "moving": cols["moving"][k],
        })
    return {**meta, "frames": frames}
