"""Fault campaign, process lifetime: SIGTERM, SIGINT or SIGKILL of a ``validate --workers N`` parent leaves no worker
process and no ``.staging`` folder behind, and the previous report stays as it was."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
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
if not Path("/proc/self/stat").is_file():
    pytest.skip("needs /proc to find the worker processes", allow_module_level=True)

GONE_S = 10.0
CLI = "import sys; from mapcheck.cli import main; sys.exit(main(sys.argv[1:]))"


def _ppid_and_state(pid: int) -> tuple[int, str] | None:
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text.rsplit(")", 1)[1].split()
    return int(fields[1]), fields[0]


def _alive(pid: int) -> bool:
    st = _ppid_and_state(pid)
    return st is not None and st[1] not in ("Z", "X")  # an unreaped zombie has exited


def _descendants(pid: int) -> set[int]:
    procs = {int(p.name): _ppid_and_state(int(p.name)) for p in Path("/proc").iterdir() if p.name.isdigit()}
    out: set[int] = set()
    frontier = {pid}
    while frontier:
        frontier = {c for c, st in procs.items() if st is not None and st[0] in frontier and c not in out}
        out |= frontier
    return {p for p in out if _alive(p)}


def _is_worker(pid: int) -> bool:
    try:
        return b"spawn_main" in Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return False


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    d = tmp_path_factory.mktemp("signals")
    b = OsmBuilder()
    crossing(b)
    logs = [write_log(d / f"drive{k}.mcap", n=400) for k in range(3)]  # 40 s each: a few seconds of work apiece
    return {"map": b.write(d / "map.osm"), "logs": logs, "small": write_log(d / "small.mcap", n=20)}


def _default_sigint() -> None:
    """The run gets SIGINT as at a terminal, even when the tests themselves were started with it ignored
    (a background job of a non-interactive shell inherits SIGINT ignored, and mapcheck keeps ignored signals so)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


class _Run:
    def __init__(self, inputs: dict[str, Any], tmp: Path, workers: int = 2) -> None:
        self.workers = workers
        self.out, self.cache = tmp / "reports" / "r", tmp / "cache"
        self.out.mkdir(parents=True)
        (self.out / "summary.json").write_text('{"previous": true}\n')
        args = [str(p) for p in inputs["logs"]] + ["--map", str(inputs["map"]), "--workers", str(workers)]
        args += ["--out", str(self.out), "--cache", str(self.cache), "--quiet"]
        self.proc = subprocess.Popen(
            [sys.executable, "-c", CLI, "validate", *args],
            cwd=tmp,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            preexec_fn=_default_sigint,
        )
        self.seen: set[int] = set()

    def wait_for_work(self, timeout: float = 90.0) -> None:
        """Until the workers run and are processing (their staging folders exist)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            assert self.proc.poll() is None, self.proc.communicate()
            self.seen |= _descendants(self.proc.pid)
            workers = [p for p in self.seen if _is_worker(p) and _alive(p)]
            want = self.workers if self.workers > 1 else 0
            if len(workers) >= want and len(self.staging()) >= max(want, 1):
                return
            time.sleep(0.05)
        pytest.fail("the workers never started processing")

    def staging(self) -> list[Path]:
        return sorted(self.cache.glob(".*.staging")) if self.cache.is_dir() else []

    def wait_gone(self, timeout: float = GONE_S) -> set[int]:
        end = time.monotonic() + timeout
        while time.monotonic() < end and any(_alive(p) for p in self.seen):
            time.sleep(0.1)
        return {p for p in self.seen if _alive(p)}

    def close(self) -> None:
        for p in [self.proc.pid, *self.seen]:
            if _alive(p):
                try:
                    os.kill(p, signal.SIGKILL)
                except OSError:
                    pass
        try:  # orphaned workers may still hold the pipes: do not wait on them forever
            self.proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            pass


@pytest.fixture()
def run(inputs: dict[str, Any], tmp_path: Path) -> Iterator[_Run]:
    r = _Run(inputs, tmp_path)
    try:
        yield r
    finally:
        r.close()


@pytest.mark.parametrize(("sig", "rc"), [(signal.SIGTERM, 143), (signal.SIGINT, 130)], ids=["SIGTERM", "SIGINT"])
def test_signal_stops_the_run_promptly_and_cleans_up(run: _Run, sig: signal.Signals, rc: int) -> None:
    run.wait_for_work()
    t0 = time.monotonic()
    run.proc.send_signal(sig)
    try:
        run.proc.wait(timeout=GONE_S)
    except subprocess.TimeoutExpired:
        pytest.fail(f"still running {GONE_S:.0f} s after {sig.name}")
    took = time.monotonic() - t0
    assert run.proc.returncode == rc
    left = run.wait_gone()
    assert not left, f"processes left after {sig.name}: {sorted(left)}"
    _, err = run.proc.communicate(timeout=GONE_S)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mapcheck: error: "), err
    assert run.staging() == [], "staging folders left behind"
    assert (run.out / "summary.json").read_text() == '{"previous": true}\n', "the previous report was touched"
    assert [p.name for p in run.out.parent.iterdir()] == ["r"]
    assert took < GONE_S


def test_sigterm_of_a_serial_run_stops_it_and_its_prefetch_process(inputs: dict[str, Any], tmp_path: Path) -> None:
    run = _Run(inputs, tmp_path, workers=1)
    try:
        run.wait_for_work()
        time.sleep(0.5)  # the log's replay (prefetch) process is running by now
        run.seen |= _descendants(run.proc.pid)
        run.proc.send_signal(signal.SIGTERM)
        run.proc.wait(timeout=GONE_S)
        assert run.proc.returncode == 143
        assert not run.wait_gone()
        _, err = run.proc.communicate(timeout=GONE_S)
        assert len(err.strip().splitlines()) == 1, err  # no traceback from the forked prefetch process
        assert run.staging() == []
    finally:
        run.close()


def test_sigkill_of_the_parent_ends_the_workers(run: _Run, inputs: dict[str, Any]) -> None:
    run.wait_for_work()
    workers = {p for p in run.seen if _is_worker(p)}
    assert len(workers) >= 2
    run.proc.kill()
    run.proc.wait(timeout=GONE_S)  # not communicate(): orphaned workers would hold its pipes open
    left = run.wait_gone()
    assert not left, f"orphaned workers still running {GONE_S:.0f} s after the parent's SIGKILL: {sorted(left)}"
    assert run.staging(), "expected the killed run's staging folders (cleaned by the next run)"
    # the next run (another log, same cache) removes the killed run's staging folders
    small = ["validate", str(inputs["small"]), "--map", str(inputs["map"]), "--quiet"]
    assert main([*small, "--out", str(run.out.parent / "next"), "--cache", str(run.cache)]) == 0
    assert run.staging() == []


def test_zero_workers_is_bad_input(inputs: dict[str, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = ["validate", str(inputs["small"]), "--map", str(inputs["map"]), "--out", str(tmp_path / "r")]
    assert main([*args, "--workers", "0", "--quiet"]) == 2
    assert "--workers" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()
