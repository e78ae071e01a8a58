"""The nightly contract under mutated inputs (hypothesis): logs and maps truncated, byte-flipped or edited.

Whatever the damage, ``mapcheck validate`` ends with rc 0 or 4 and a complete report (issues reported), or rc 2
and one line on stderr with nothing written; never a traceback, never a half-written report, never a process or
a staging folder left behind.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mapcheck.cli import main
from mapcheck.sim.drive import DriveConfig, simulate_drive
from mapcheck.sim.synth import simulate_world

REPORT_FILES = ("summary.json", "changes.geojson", "report.html")


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder with a small town's map and 6 s drives in two log formats (the files to mutate)."""
    d = tmp_path_factory.mktemp("contract")
    simulate_world(d / "world", 7, "grid", 200.0, (49.0, 8.4))
    shutil.copyfile(d / "world" / "map.osm", d / "map.osm")
    for fmt, name in (("mcap", "drive.mcap"), ("ros1", "drive.bag")):
        simulate_drive(d / "world", d / name, DriveConfig(duration_s=6.0, seed=3, fmt=fmt))
    return d


def _children(settle_s: float = 0.0, before: set[int] | None = None) -> set[int]:
    """Live child processes of this process (from /proc); with ``settle_s``, wait that long for extra ones to end."""
    deadline = time.monotonic() + settle_s
    while True:
        kids = _live_children()
        if before is None or kids <= before or time.monotonic() >= deadline:
            return kids
        time.sleep(0.1)


def _live_children() -> set[int]:
    """Live child processes of this process (from /proc)."""
    me = os.getpid()
    kids = set()
    for p in Path("/proc").iterdir():
        if not p.name.isdigit():
            continue
        try:
            stat = (p / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(stat[1]) == me and stat[0] != "Z":
            kids.add(int(p.name))
    return kids


def _mutate(data: bytes, kind: str, where: float, value: int) -> bytes:
    k = int(where * max(len(data) - 1, 0))
    if kind == "truncate":
        return data[:k]
    if kind == "flip":
        return data[:k] + bytes([data[k] ^ (value or 1)]) + data[k + 1:] if data else data
    # "edit": overwrite a run of bytes, as a corrupted field would
    return data[:k] + bytes([value]) * 16 + data[k + 16:]


def _run(tmp: Path, log_name: str, log: bytes, osm: bytes) -> tuple[int, str, Path]:
    work = tmp / "run"
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir()
    (work / log_name).write_bytes(log)
    (work / "map.osm").write_bytes(osm)
    out = work / "report"
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        rc = main(["validate", str(work / log_name), "--map", str(work / "map.osm"), "--out", str(out), "--quiet"])
    return rc, err.getvalue(), out


def _check_contract(rc: int, stderr: str, out: Path, before: set[int]) -> None:
    assert "Traceback" not in stderr, stderr
    assert rc in (0, 2, 4), (rc, stderr)
    if rc == 2:
        lines = [ln for ln in stderr.splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("mapcheck: error: "), stderr
        assert not out.exists(), "a refused run wrote a report"
    else:
        for name in REPORT_FILES:
            assert (out / name).is_file(), f"report without {name}"
        summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
        assert isinstance(summary.get("issues", []), list)
    assert not list(out.parent.rglob("*.staging")), "staging folder left behind"
    # multiprocessing's resource tracker is one helper per interpreter, ending with it: not a run's process
    left = {p for p in _children(10.0, before) - before if "multiprocessing.resource_tracker" not in _cmd(p)}
    assert not left, f"processes left behind: {[(p, _cmd(p)) for p in left]}"


def _cmd(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()[:200]
    except OSError:
        return "?"


settings_ = settings(max_examples=12, deadline=None, derandomize=True,
                     suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


@settings_
@given(
    log_name=st.sampled_from(["drive.mcap", "drive.bag"]),
    kind=st.sampled_from(["truncate", "flip", "edit"]),
    where=st.floats(0.0, 1.0),
    value=st.integers(0, 255),
)
def test_mutated_logs_keep_the_contract(
    inputs: Path, tmp_path: Path, log_name: str, kind: str, where: float, value: int
) -> None:
    before = _children()
    log = _mutate((inputs / log_name).read_bytes(), kind, where, value)
    rc, stderr, out = _run(tmp_path, log_name, log, (inputs / "map.osm").read_bytes())
    _check_contract(rc, stderr, out, before)


@settings_
@given(kind=st.sampled_from(["truncate", "flip", "edit"]), where=st.floats(0.0, 1.0), value=st.integers(0, 255))
def test_mutated_maps_keep_the_contract(
    inputs: Path, tmp_path: Path, kind: str, where: float, value: int
) -> None:
    before = _children()
    osm = _mutate((inputs / "map.osm").read_bytes(), kind, where, value)
    rc, stderr, out = _run(tmp_path, "drive.mcap", (inputs / "drive.mcap").read_bytes(), osm)
    _check_contract(rc, stderr, out, before)
