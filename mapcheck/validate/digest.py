"""Content digests of logs, maps and checkpoints: the cache and the report name inputs by them."""

from __future__ import annotations

import hashlib
from pathlib import Path


def checkpoint_sha256(weights: Path, sidecar: Path) -> str:
    """SHA-256 of a checkpoint's weights and its sidecar metadata (threshold and rates change results too)."""
    parts = [file_sha256(weights)] + ([file_sha256(sidecar)] if sidecar.is_file() else [])
    return hashlib.sha256("|".join(parts).encode()).hexdigest()


def file_sha256(path: Path, chunk: int = 1 << 20) -> str:
    """SHA-256 of a file (or of all files of a folder, in name order)."""
    h = hashlib.sha256()
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    for p in files:
        h.update(p.name.encode())
        with p.open("rb") as fh:
            while b := fh.read(chunk):
                h.update(b)
    return h.hexdigest()
