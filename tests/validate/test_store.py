"""The evidence store: GeoParquet entries that read back exactly, atomic writes, misses instead of errors."""

from __future__ import annotations

import json
import threading
from pathlib import Path
from typing import Any

import pytest

from mapcheck.cli import main
from mapcheck.validate.store import EvidenceStore, store_key


def _doc(n_frames: int = 3) -> dict[str, Any]:
    frames = [
        {
            "stamp_ns": 1_000_000_000 * (k + 1),
            "pose": [10.0 + k, -2.5, 0.25],
            "detections": [[1.0, 2.0, 4.5, 2.25, 0.93], [7.0, 7.0, 8.0, 9.5, 0.51]] if k % 2 == 0 else [],
            "stopped": [[3.0, 4.0, 1.5]] if k == 1 else [],
            "moving": [[7.0, 1.0, 2.0, 3.0, -4.0]],
        }
        for k in range(n_frames)
    ]
    return {"log": "drive0.mcap", "sha256": "ab" * 32, "issues": [{"kind": "gap", "message": "a gap"}],
            "stages_s": {"total": 1.5}, "log_duration_s": 6.0, "frames": frames, "ego_trace": [[0.0, 1.0, 2.0]]}


def test_an_entry_reads_back_as_written(tmp_path: Path) -> None:
    st = EvidenceStore(tmp_path / "store")
    key = store_key("ab" * 32, "cd" * 32, "ef" * 8)
    assert not st.has(key) and st.read(key) is None
    st.write(key, _doc(), {1_000_000_000: b"\x89PNG-one", 3_000_000_000: b"\x89PNG-three"})
    got = st.read(key)
    assert got is not None
    doc, snaps = got
    assert doc["frames"] == _doc()["frames"]
    assert {k: v for k, v in doc.items() if k not in ("frames", "key", "format")} == {
        k: v for k, v in _doc().items() if k != "frames"
    }
    assert sorted(snaps) == [1_000_000_000, 3_000_000_000]
    assert st.read_bytes(snaps[3_000_000_000]) == b"\x89PNG-three"


def test_entries_are_geoparquet_that_geopandas_reads(tmp_path: Path) -> None:
    import geopandas

    st = EvidenceStore(tmp_path)
    key = store_key("ab" * 32, "cd" * 32, "ef" * 8)
    st.write(key, _doc(), {})
    files = list((tmp_path / "evidence").rglob("*.parquet"))
    assert len(files) == 1
    gdf = geopandas.read_parquet(files[0])
    assert len(gdf) == 3 and gdf.geometry.iloc[0].geom_type == "MultiLineString"
    assert gdf.geometry.iloc[1] is None and list(gdf.stamp_ns) == [1_000_000_000, 2_000_000_000, 3_000_000_000]


def test_a_damaged_or_foreign_file_is_a_miss(tmp_path: Path) -> None:
    st = EvidenceStore(tmp_path)
    key = store_key("ab" * 32, "cd" * 32, "ef" * 8)
    st.write(key, _doc(), {})
    path = next((tmp_path / "evidence").rglob("*.parquet"))
    path.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])
    assert st.read(key) is None
    other = store_key("01" * 32, "cd" * 32, "ef" * 8)
    st.write(other, _doc(), {})
    next(p for p in (tmp_path / "evidence").rglob("*.parquet") if other in p.name).rename(path)
    assert st.read(key) is None  # a file under the wrong name is not this key's evidence


def test_concurrent_writers_of_one_key_leave_one_whole_file(tmp_path: Path) -> None:
    st = EvidenceStore(tmp_path)
    key = store_key("ab" * 32, "cd" * 32, "ef" * 8)
    threads = [threading.Thread(target=st.write, args=(key, _doc(40), {})) for _ in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert [p.name for p in (tmp_path / "evidence").rglob("*") if p.is_file()] == [f"{key}.parquet"]
    got = st.read(key)
    assert got is not None and len(got[0]["frames"]) == 40


def test_file_urls_work_like_folders(tmp_path: Path) -> None:
    st = EvidenceStore(f"file://{tmp_path}/s")
    key = store_key("ab" * 32, "cd" * 32, "ef" * 8)
    st.write(key, _doc(), {})
    assert EvidenceStore(tmp_path / "s").read(key) is not None


def test_store_info_lists_entries(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    st = EvidenceStore(tmp_path)
    st.write(store_key("ab" * 32, "cd" * 32, "ef" * 8), _doc(), {})
    assert main(["store", "info", str(tmp_path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [(e["log"], e["frames"], e["duration_s"]) for e in out["entries"]] == [("drive0.mcap", 3, 6.0)]
    assert main(["store", "info", str(tmp_path / "nope")]) == 2
    assert capsys.readouterr().err.startswith("mapcheck: error: evidence store not found")
