"""Fault campaign, outputs: the report folder appears whole or not at all (timing.json and fixed_map.osm included),
with umask permissions, a summary.json that does not depend on the cache, and an unwritable --out or a full disk
reported at once, naming the path."""

from __future__ import annotations

import errno
import json
import os
import stat
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from mapcheck.cli import main
from mapcheck.model.checkpoint import DEFAULT_CHECKPOINT, checkpoint_paths
from tests.hdmap.osm_fixtures import OsmBuilder, crossing
from tests.logs.helpers import write_log

if not checkpoint_paths(DEFAULT_CHECKPOINT)[0].is_file():
    pytest.skip("the default checkpoint is not installed (tools/train_default.sh trains it)", allow_module_level=True)


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    d = tmp_path_factory.mktemp("atomic")
    b = OsmBuilder()
    crossing(b)
    return {"map": b.write(d / "map.osm"), "logs": [write_log(d / f"drive{k}.mcap", n=15) for k in range(2)]}


def _args(inputs: dict[str, Any], out: Path, cache: Path, *more: str) -> list[str]:
    logs = [str(p) for p in inputs["logs"]]
    return ["validate", *logs, "--map", str(inputs["map"]), "--out", str(out), "--cache", str(cache), "--quiet", *more]


def _tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture()
def previous(inputs: dict[str, Any], tmp_path: Path) -> Iterator[tuple[Path, Path, dict[str, bytes]]]:
    """A finished report (with fixed map) plus a marker file only the previous report has."""
    out, cache = tmp_path / "reports" / "r", tmp_path / "cache"
    assert main(_args(inputs, out, cache, "--write-fixed-map")) in (0, 3)
    assert (out / "timing.json").is_file() and (out / "fixed_map.osm").is_file()
    (out / "marker.txt").write_text("previous report\n")
    yield out, cache, _tree(out)


def _assert_untouched(out: Path, before: dict[str, bytes]) -> None:
    assert _tree(out) == before, "the previous report was replaced or changed"
    leftovers = [p.name for p in out.parent.iterdir() if p != out]
    assert leftovers == [], f"half-new report folders left behind: {leftovers}"


def test_failed_fixed_map_leaves_the_previous_report(
    inputs: dict[str, Any],
    previous: tuple[Path, Path, dict[str, bytes]],
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    out, cache, before = previous

    def boom(*a: object, **k: object) -> int:
        raise OSError(errno.EIO, "Input/output error", str(out / "fixed_map.osm"))

    monkeypatch.setattr("mapcheck.report.fixed_map.write_fixed_map", boom)
    capsys.readouterr()
    assert main(_args(inputs, out, cache, "--write-fixed-map")) == 1
    _assert_untouched(out, before)


def test_failed_timing_write_leaves_the_previous_report(
    inputs: dict[str, Any], previous: tuple[Path, Path, dict[str, bytes]], monkeypatch: pytest.MonkeyPatch
) -> None:
    import mapcheck.validate.run as run

    out, cache, before = previous
    real = run.write_text_atomic

    def failing(path: str | Path, text: str) -> None:
        if Path(path).name == "timing.json":
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        real(path, text)

    monkeypatch.setattr(run, "write_text_atomic", failing)
    assert main(_args(inputs, out, cache)) == 1
    _assert_untouched(out, before)


@pytest.mark.parametrize("umask", [0o022, 0o027], ids=oct)
def test_reports_and_cache_entries_respect_the_umask(inputs: dict[str, Any], tmp_path: Path, umask: int) -> None:
    out, cache = tmp_path / "r", tmp_path / "cache"
    old = os.umask(umask)
    try:
        assert main(_args(inputs, out, cache, "--write-fixed-map")) in (0, 3)
    finally:
        os.umask(old)
    want_file, want_dir = 0o666 & ~umask, 0o777 & ~umask
    for root in (out, cache):
        paths = [root, *root.rglob("*")]
        assert any(p.is_file() for p in paths)
        for p in paths:
            mode = stat.S_IMODE(p.stat().st_mode)
            assert mode == (want_dir if p.is_dir() else want_file), f"{p}: {oct(mode)}"


def test_summary_is_the_same_from_the_cache(inputs: dict[str, Any], tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    # separate reports folders: a report's history compares with the previous report of its own folder
    a, b = tmp_path / "night_a" / "r", tmp_path / "night_b" / "r"
    assert main(_args(inputs, a, cache)) == 0
    assert main(_args(inputs, b, cache)) == 0
    assert (a / "summary.json").read_bytes() == (b / "summary.json").read_bytes()
    # whether a log came from the cache is a fact of the run: timing.json says it
    first = json.loads((a / "timing.json").read_text())["logs"]
    again = json.loads((b / "timing.json").read_text())["logs"]
    assert [e["cached"] for e in first] == [False, False] and [e["cached"] for e in again] == [True, True]
    assert [e["name"] for e in first] == [p.name for p in inputs["logs"]]


def _no_processing(monkeypatch: pytest.MonkeyPatch) -> None:
    def fail(*a: object, **k: object) -> None:
        raise AssertionError("a log was processed before --out was checked")

    monkeypatch.setattr("mapcheck.validate.local.process_log", fail)


def _one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mapcheck: error: "), err
    return lines[0]


def test_out_under_a_file_fails_before_processing(
    inputs: dict[str, Any], tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "plain").write_text("not a folder\n")
    out = tmp_path / "plain" / "report"  # fails for root too
    _no_processing(monkeypatch)
    capsys.readouterr()
    assert main(_args(inputs, out, tmp_path / "cache")) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert str(out) in line and "--out" in line and ".tmp" not in line


def test_out_in_a_read_only_folder_fails_before_processing(
    inputs: dict[str, Any], tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        if os.geteuid() == 0:
            pytest.skip("root ignores folder permissions (the regular-file parent test covers root)")
        out = ro / "sub" / "report"
        _no_processing(monkeypatch)
        capsys.readouterr()
        assert main(_args(inputs, out, tmp_path / "cache")) == 2
        line = _one_error_line(capsys.readouterr().err)
        assert str(out) in line and "--out" in line and ".tmp" not in line
    finally:
        ro.chmod(0o700)


def test_full_disk_names_the_output_and_what_to_do(
    inputs: dict[str, Any], tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def full(*a: object, **k: object) -> str:
        raise OSError(errno.ENOSPC, "No space left on device")  # as from a write(): no file name

    monkeypatch.setattr("mapcheck.report.writer.render_html", full)
    out = tmp_path / "r"
    capsys.readouterr()
    assert main(_args(inputs, out, tmp_path / "cache")) == 1
    line = _one_error_line(capsys.readouterr().err)
    assert line.startswith("mapcheck: error: no space left on device while writing ")
    assert str(out) in line and ".tmp" not in line and "free space" in line
    assert not out.exists() and [p.name for p in tmp_path.iterdir() if p.name.startswith(".r.")] == []
