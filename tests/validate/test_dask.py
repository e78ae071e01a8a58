"""validate on a real Dask cluster (a scheduler and two workers on 127.0.0.1, started and stopped here)."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from mapcheck.validate.inputs import LogInput
from mapcheck.validate.run import validate
from tests.validate.helpers import small_town

pytestmark = pytest.mark.slow


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait_port(port: int, timeout_s: float = 60.0) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.2)
    raise TimeoutError(f"nothing listens on 127.0.0.1:{port}")


class Cluster:
    """A dask scheduler and workers as child processes of the test."""

    def __init__(self, tmp: Path, n_workers: int = 2) -> None:
        self.port = _free_port()
        self.address = f"tcp://127.0.0.1:{self.port}"
        env = {**os.environ, "DASK_DISTRIBUTED__WORKER__DAEMON": "False", "OMP_NUM_THREADS": "1"}
        log = (tmp / "dask.log").open("ab")
        self.scheduler = subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port",
             str(self.port), "--no-dashboard"], stdout=log, stderr=log, env=env, start_new_session=True)
        _wait_port(self.port)
        self.workers = [
            subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", self.address, "--nthreads", "1",
                              "--nworkers", "1", "--host", "127.0.0.1", "--no-dashboard", "--no-nanny"],
                             stdout=log, stderr=log, env=env, start_new_session=True)
            for _ in range(n_workers)
        ]
        self._wait_workers(n_workers)

    def _wait_workers(self, n: int, timeout_s: float = 90.0) -> None:
        from distributed import Client

        with Client(self.address, timeout="30s") as c:
            c.wait_for_workers(n, timeout=timeout_s)

    def stop(self) -> None:
        for p in [*self.workers, self.scheduler]:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        for p in [*self.workers, self.scheduler]:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(timeout=10)


@pytest.fixture(scope="module")
def town(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Path]]:
    return small_town(tmp_path_factory.mktemp("dask_town"), (20, 21, 22))


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Cluster]:
    c = Cluster(tmp_path_factory.mktemp("dask"))
    try:
        yield c
    finally:
        c.stop()


def _findings(out: Path) -> str:
    return (out / "changes.geojson").read_text(encoding="utf-8")


def test_scheduler_gives_the_findings_of_one_process_and_reruns_do_no_work(
    town: tuple[Path, list[Path]], cluster: Cluster, tmp_path: Path
) -> None:
    map_path, logs = town
    inputs = [LogInput((p,)) for p in logs[:2]]
    one = validate(inputs, map_path, tmp_path / "one" / "r", store=tmp_path / "one" / "store")
    dist = validate(inputs, map_path, tmp_path / "dist" / "r", store=tmp_path / "dist" / "store",
                    scheduler=cluster.address)
    assert _findings(dist.out_dir) == _findings(one.out_dir)
    assert (dist.out_dir / "summary.json").read_bytes() == (one.out_dir / "summary.json").read_bytes()
    assert dist.processed == [lg.name for lg in inputs]
    again = validate(inputs, map_path, tmp_path / "dist" / "r2", store=tmp_path / "dist" / "store",
                     scheduler=cluster.address)
    assert again.processed == [] and _findings(again.out_dir) == _findings(one.out_dir)
    more = validate([*inputs, LogInput((logs[2],))], map_path, tmp_path / "dist" / "r3",
                    store=tmp_path / "dist" / "store", scheduler=cluster.address)
    assert more.processed == [logs[2].name]


def test_a_corrupt_log_among_good_ones_is_skipped_with_its_reason(
    town: tuple[Path, list[Path]], cluster: Cluster, tmp_path: Path
) -> None:
    map_path, logs = town
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + os.urandom(4096))
    res = validate([LogInput((logs[0],)), LogInput((bad,))], map_path, tmp_path / "r", store=tmp_path / "store",
                   scheduler=cluster.address)
    summary = json.loads((res.out_dir / "summary.json").read_text(encoding="utf-8"))
    skipped = summary["skipped_logs"]
    assert [s["log"] for s in skipped] == ["bad.mcap"] and skipped[0]["reason"]
    assert res.processed == [logs[0].name, "bad.mcap"]  # both attempted; the bad one failed every retry


def test_killing_a_worker_mid_run_gives_the_same_findings(
    town: tuple[Path, list[Path]], tmp_path: Path
) -> None:
    map_path, logs = town
    inputs = [LogInput((p,)) for p in logs]
    ref = validate(inputs, map_path, tmp_path / "ref" / "r", store=tmp_path / "ref" / "store")
    c = Cluster(tmp_path, n_workers=2)
    try:
        import threading

        def kill_one() -> None:
            time.sleep(4.0)
            os.killpg(c.workers[0].pid, signal.SIGKILL)

        threading.Thread(target=kill_one, daemon=True).start()
        res = validate(inputs, map_path, tmp_path / "k" / "r", store=tmp_path / "k" / "store", scheduler=c.address)
    finally:
        c.stop()
    assert _findings(res.out_dir) == _findings(ref.out_dir)


def test_workers_n_runs_a_local_cluster_with_the_findings_of_one_process(
    town: tuple[Path, list[Path]], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import distributed

    map_path, logs = town
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + os.urandom(4096))
    inputs = [LogInput((p,)) for p in logs[:2]]
    one = validate(inputs, map_path, tmp_path / "one" / "r", store=tmp_path / "one" / "store")
    started: list[int] = []
    real = distributed.LocalCluster

    def spy(*a: object, **k: object) -> object:
        started.append(int(k["n_workers"]))  # type: ignore[call-overload]
        assert k["host"] == "127.0.0.1"
        return real(*a, **k)  # type: ignore[no-untyped-call]

    monkeypatch.setattr(distributed, "LocalCluster", spy)
    two = validate([*inputs, LogInput((bad,))], map_path, tmp_path / "two" / "r", store=tmp_path / "two" / "store",
                   workers=2)
    assert started == [2]
    assert _findings(two.out_dir) == _findings(one.out_dir)
    summary = json.loads((two.out_dir / "summary.json").read_text(encoding="utf-8"))
    assert [s["log"] for s in summary["skipped_logs"]] == ["bad.mcap"]
    assert not list((tmp_path / "two" / "store").glob(".*.staging"))


def test_local_workers_run_without_dasks_malloc_trim_threshold() -> None:
    import dask

    from mapcheck.validate.cluster import worker_environ

    with dask.config.set({"distributed.nanny.pre-spawn-environ": {"MALLOC_TRIM_THRESHOLD_": 65536,
                                                                   "OMP_NUM_THREADS": 1}}):
        assert worker_environ() == {"OMP_NUM_THREADS": 1}
