"""Per-log results in and out of the evidence store: keys, staging folders, saving and loading LogResults.

For a local store the staging folders are ``<store>/.<key>.staging`` and stored snapshots are read in place; for
a remote store (an fsspec URL) staging and the snapshots of the logs processed in this run are in a local
temporary folder, and results read back from the store come without snapshots.
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Iterable
from dataclasses import replace
from pathlib import Path

from mapcheck.validate.process import LogResult
from mapcheck.validate.resultdoc import parse_result, result_doc
from mapcheck.validate.store import EvidenceStore


class StoreSink:
    """A ResultSink (validate/local.py) over an EvidenceStore."""

    def __init__(self, store: EvidenceStore) -> None:
        self.store = store
        self._tmp: tempfile.TemporaryDirectory[str] | None = None
        self.staging_root = Path(store.root) if store.local else Path(self._local_tmp()) / "staging"
        self.kept = Path(store.root) if store.local else Path(self._local_tmp()) / "kept"

    def _local_tmp(self) -> str:
        if self._tmp is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="mapcheck-run-")
        return self._tmp.name

    def staging(self, key: str) -> Path:
        """The folder a log's snapshots are written to while it is processed."""
        return self.staging_root / f".{key}.staging"

    def save(self, key: str, res: LogResult) -> LogResult:
        """Write the result and its snapshots to the store; returns it with the snapshots' stored paths."""
        pngs = {stamp: png.read_bytes() for stamp, png in res.snapshots.items()}
        self.store.write(key, result_doc(res), pngs)
        if self.store.local:
            snaps = {s: Path(self.store.snapshot_dir(key)) / f"{s}.png" for s in pngs}
        else:  # keep this run's snapshots locally for the report
            keep = self.kept / key
            keep.mkdir(parents=True, exist_ok=True)
            snaps = {}
            for s, data in pngs.items():
                (keep / f"{s}.png").write_bytes(data)
                snaps[s] = keep / f"{s}.png"
        shutil.rmtree(self.staging(key), ignore_errors=True)
        return replace(res, snapshots=snaps)

    def discard(self, keys: Iterable[str]) -> None:
        """Remove the staging folders of ``keys``."""
        for key in keys:
            shutil.rmtree(self.staging(key), ignore_errors=True)

    def load(self, key: str) -> LogResult | None:
        """The stored result of ``key`` (marked cached), or None when absent, unreadable or mis-shaped."""
        got = self.store.read(key)
        if got is None:
            return None
        doc, snaps = got
        paths = {s: Path(p) for s, p in snaps.items()} if self.store.local else {}
        try:
            return parse_result(doc, paths)
        except (ValueError, RecursionError):
            return None

    def close(self) -> None:
        """Remove the run's local temporary folder (remote stores)."""
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None
