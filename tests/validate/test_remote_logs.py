"""Logs on object stores: ``s3://`` logs through a real S3-compatible server (moto's, on 127.0.0.1), ``memory://``
and ``file://`` URLs. The worker fetches its log to a temp file; identities come from metadata, not bytes."""

from __future__ import annotations

import importlib.util
import json
import logging
import shutil
import tempfile
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from mapcheck.cli import main
from mapcheck.errors import InputError, InputNotFoundError, LogError, RunError
from mapcheck.logs.replay import open_log
from mapcheck.model.checkpoint import DEFAULT_CHECKPOINT, checkpoint_paths
from mapcheck.validate.inputs import LogInput, expand_logs
from mapcheck.validate.remote import fetched
from mapcheck.validate.run import validate
from tests.hdmap.osm_fixtures import OsmBuilder, crossing
from tests.logs.helpers import write_log

s3fs = pytest.importorskip("s3fs")
moto_server = pytest.importorskip("moto.server")

needs_model = pytest.mark.skipif(not checkpoint_paths(DEFAULT_CHECKPOINT)[0].is_file(),
                                 reason="the default checkpoint is not installed (tools/train_default.sh trains it)")


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("remote")
    b = OsmBuilder()
    crossing(b)
    bag = write_log(d / "bag", "sqlite3", n=10)  # a rosbag2 folder: metadata.yaml + .db3
    assert (bag / "metadata.yaml").is_file()
    return {"map": b.write(d / "map.osm"), "log": write_log(d / "drive.mcap", n=40),
            "other": write_log(d / "other.mcap", n=30), "bag": bag}


@pytest.fixture(scope="module")
def server() -> Iterator[str]:
    logging.getLogger("werkzeug").setLevel(logging.ERROR)  # no request lines on stderr
    srv = moto_server.ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    srv.start()
    try:
        host, port = srv.get_host_and_port()
        yield f"http://{host}:{port}"
    finally:
        srv.stop()


@pytest.fixture()
def s3(server: str, monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Iterator[Any]:
    """s3fs pointed at the server through the standard AWS environment; a fresh bucket per test."""
    for k, v in {"AWS_ENDPOINT_URL": server, "AWS_ACCESS_KEY_ID": "testing", "AWS_SECRET_ACCESS_KEY": "testing",
                 "AWS_DEFAULT_REGION": "us-east-1", "AWS_CONFIG_FILE": str(tmp_path / "none"),
                 "AWS_SHARED_CREDENTIALS_FILE": str(tmp_path / "none"), "AWS_EC2_METADATA_DISABLED": "true"}.items():
        monkeypatch.setenv(k, v)
    monkeypatch.delenv("AWS_PROFILE", raising=False)
    monkeypatch.delenv("AWS_SESSION_TOKEN", raising=False)
    s3fs.S3FileSystem.clear_instance_cache()  # an instance made before keeps its endpoint
    fs = s3fs.S3FileSystem()
    fs.bucket = f"logs-{uuid.uuid4().hex[:8]}"
    fs.mkdir(fs.bucket)
    try:
        yield fs
    finally:
        s3fs.S3FileSystem.clear_instance_cache()


@pytest.fixture()
def tmpdir_for_fetch(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    d = tmp_path / "systmp"
    d.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(d))  # this process
    monkeypatch.setenv("TMPDIR", str(d))  # worker processes started in the test
    return d


def _put(fs: Any, src: Path, key: str) -> str:
    if src.is_dir():
        for p in sorted(src.rglob("*")):
            if p.is_file():
                fs.pipe_file(f"{fs.bucket}/{key}/{p.relative_to(src)}", p.read_bytes())
    else:
        fs.pipe_file(f"{fs.bucket}/{key}", src.read_bytes())
    return f"s3://{fs.bucket}/{key}"


def _frames(res: Any) -> list[tuple[int, Any, Any]]:
    return [(f.stamp_ns, (f.map_T_ego.x_m, f.map_T_ego.y_m, f.map_T_ego.yaw_rad),
             [d.as_array().round(6).tolist() for d in f.detections]) for r in res.results for f in r.frames]


def _findings(res: Any) -> list[tuple[Any, ...]]:
    return [(f.finding, f.stop_line_id, round(f.confidence, 6), f.observations, f.detections, f.logs)
            for f in res.findings]


@needs_model
def test_an_s3_log_gives_the_local_findings_and_a_rerun_does_no_work(
    inputs: dict[str, Path], s3: Any, tmp_path: Path, tmpdir_for_fetch: Path
) -> None:
    url = _put(s3, inputs["log"], "night/drive.mcap")
    bad = url.replace("drive.mcap", "bad.mcap")
    s3.pipe_file(bad.removeprefix("s3://"), b"not a log at all")
    local = validate([LogInput((inputs["log"],))], inputs["map"], tmp_path / "local" / "r",
                     store=tmp_path / "local" / "store")
    logs = expand_logs([url, bad])
    assert [lg.name for lg in logs] == ["drive.mcap", "bad.mcap"] and all(lg.remote for lg in logs)
    remote = validate(logs, inputs["map"], tmp_path / "s3" / "r", store=tmp_path / "s3" / "store")

    assert remote.processed == ["drive.mcap", "bad.mcap"]
    assert _frames(remote) == _frames(local) and len(_frames(local)) > 0
    assert _findings(remote) == _findings(local) and len(_findings(local)) > 0
    assert (remote.out_dir / "changes.geojson").read_text() == (local.out_dir / "changes.geojson").read_text()
    summary = json.loads((tmp_path / "s3" / "r" / "summary.json").read_text())
    by_name = {lg["name"]: lg for lg in summary["inputs"]["logs"]}
    assert by_name["drive.mcap"]["path"] == [url]
    assert by_name["bad.mcap"]["skipped"]["kind"] == "log_unreadable"
    text = json.dumps(by_name["bad.mcap"])
    assert bad in text and "mapcheck-fetch" not in text  # issues name the URL, not the temp copy
    assert "fetch" in remote.results[0].stages_s
    assert list(tmpdir_for_fetch.glob("mapcheck-fetch-*")) == []  # the downloads are gone

    again = validate(expand_logs([url, bad]), inputs["map"], tmp_path / "s3" / "r2", store=tmp_path / "s3" / "store")
    assert again.processed == []
    assert _frames(again) == _frames(local)


def test_the_identity_comes_from_metadata_and_follows_the_content(
    inputs: dict[str, Path], s3: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    url = _put(s3, inputs["log"], "drive.mcap")
    first = expand_logs([url])[0].sha256()
    assert LogInput.from_specs([url]).sha256() == first  # a worker's LogInput: the same identity
    with monkeypatch.context() as m:  # no byte of the object is read for its identity
        m.setattr(s3fs.S3FileSystem, "open", lambda *a, **k: pytest.fail("the identity downloaded the log"))
        m.setattr(s3fs.S3FileSystem, "_cat_file", lambda *a, **k: pytest.fail("the identity downloaded the log"))
        assert LogInput.from_specs([url]).sha256() == first
    _put(s3, inputs["log"], "drive.mcap")  # the same bytes again: the same ETag
    assert LogInput.from_specs([url]).sha256() == first
    _put(s3, inputs["other"], "drive.mcap")  # other bytes: another identity, so another store key
    assert LogInput.from_specs([url]).sha256() != first
    assert LogInput((inputs["log"],)).sha256() != first  # a URL's identity is not the local content digest
    s3.rm_file(url.removeprefix("s3://"))  # gone after the logs were listed: a one-line RunError naming it
    with pytest.raises(RunError, match="cannot read the log " + url):
        LogInput.from_specs([url]).sha256()


def test_s3_globs_joins_lists_and_rosbag2_folders(inputs: dict[str, Path], s3: Any, tmp_path: Path) -> None:
    a = _put(s3, inputs["log"], "night/a.mcap")
    b = _put(s3, inputs["other"], "night/b.mcap")
    _put(s3, inputs["log"], "night/notes.txt")
    bag = _put(s3, inputs["bag"], "night/bag")
    s3.pipe_file(f"{s3.bucket}/night/junk/x.bin", b"x")  # a folder that is no bag: not a log of the glob
    assert [lg.paths for lg in expand_logs([f"s3://{s3.bucket}/night/*.mcap"])] == [(a,), (b,)]
    assert [lg.name for lg in expand_logs([f"s3://{s3.bucket}/night/*"])] == ["a.mcap", "b.mcap", "bag",
                                                                               "notes.txt"]
    joined = expand_logs([f"{a}+{b}"])
    assert [lg.paths for lg in joined] == [(a, b)] and joined[0].name == "a.mcap (+1)"
    listing = tmp_path / "tonight.txt"
    listing.write_text(f"# tonight\n{a}\n{a}+{b}\n{inputs['log']}\n")
    assert [lg.paths for lg in expand_logs([f"@{listing}"])] == [(a,), (a, b), (inputs["log"],)]
    with pytest.raises(InputError, match="metadata.yaml"):
        expand_logs([f"s3://{s3.bucket}/night/junk"])

    (bag_log,) = expand_logs([bag + "/"])
    assert bag_log.paths == (bag,) and bag_log.name == "bag"
    with open_log([inputs["bag"]]) as want, fetched(bag_log.paths, tmp_path / "t") as got:
        assert (got.paths[0] / "metadata.yaml").is_file()
        with open_log(got.paths) as replay:
            assert replay.counts == want.counts
    assert list((tmp_path / "t").iterdir()) == []
    assert LogInput.from_specs([bag]).sha256() == bag_log.sha256()


def _one_error_line(capsys: pytest.CaptureFixture[str]) -> str:
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mapcheck: error: "), lines
    return lines[0]


def test_missing_urls_and_unknown_protocols_are_one_line_errors(
    inputs: dict[str, Path], s3: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["--map", str(inputs["map"]), "--out", str(tmp_path / "r"), "--quiet"]
    missing = f"s3://{s3.bucket}/nope.mcap"
    assert main(["validate", missing, *args]) == 2
    assert missing in _one_error_line(capsys)
    assert main(["validate", f"s3://{s3.bucket}/*.mcap", *args]) == 2
    assert "no log matches" in _one_error_line(capsys)
    assert main(["validate", "nope://bucket/x.mcap", *args]) == 2
    line = _one_error_line(capsys)
    assert "nope://bucket/x.mcap" in line and "unknown protocol" in line
    assert main(["validate", "s3://no-such-bucket-here/x.mcap", *args]) == 2
    assert "s3://no-such-bucket-here/x.mcap" in _one_error_line(capsys)
    if importlib.util.find_spec("gcsfs") is None:
        assert main(["validate", "gs://bucket/x.mcap", *args]) == 2
        line = _one_error_line(capsys)
        assert "gs://bucket/x.mcap" in line and "pip install gcsfs" in line
    assert not (tmp_path / "r").exists()
    with pytest.raises(InputNotFoundError):
        expand_logs([missing])


def test_file_urls_are_local_paths(inputs: dict[str, Path], tmp_path: Path) -> None:
    log = inputs["log"]
    (lg,) = expand_logs([f"file://{log}"])
    assert lg.paths == (log,) and not lg.remote
    assert lg.sha256() == LogInput((log,)).sha256()  # the local content digest: store keys do not change
    assert [x.paths for x in expand_logs([f"file://{log.parent}/*.mcap"])] == [(log,), (inputs["other"],)]
    assert [x.paths for x in expand_logs([f"file://{log}+file://{inputs['other']}"])] == [(log, inputs["other"])]
    with fetched(lg.paths) as got:  # a local log is replayed where it is
        assert got.paths == [log]


def test_memory_urls_fetch_to_a_temp_folder_that_goes_also_on_error(tmp_path: Path) -> None:
    import fsspec

    fs = fsspec.filesystem("memory")
    root = f"/mapcheck-test-{uuid.uuid4().hex[:8]}"
    fs.pipe_file(f"{root}/run+1.mcap", b"0123456789" * 1000)
    try:
        (lg,) = expand_logs([f"memory://{root}/run+1.mcap"])  # exists as given: one log, plus and all
        assert lg.paths == (f"memory://{root}/run+1.mcap",) and lg.name == "run+1.mcap"
        assert LogInput.from_specs(lg.specs()) == lg
        tmp = tmp_path / "t"
        tmp.mkdir()
        with pytest.raises(LogError) as err, fetched(lg.paths, tmp) as got:
            assert got.paths[0].read_bytes() == b"0123456789" * 1000
            raise LogError(f"{got.paths[0]} broke after 3 messages", where=str(got.paths[0]))
        assert err.value.message == f"memory://{root}/run+1.mcap broke after 3 messages, memory://{root}/run+1.mcap"
        assert list(tmp.iterdir()) == []
        with pytest.raises(RunError, match="cannot fetch"), fetched((lg.paths[0], f"memory://{root}/gone.mcap"), tmp):
            pass
        assert list(tmp.iterdir()) == []
        with pytest.raises(InputNotFoundError, match="gone.mcap"):
            expand_logs([f"memory://{root}/gone.mcap"])
    finally:
        fs.rm(root, recursive=True)
        shutil.rmtree(tmp_path / "t", ignore_errors=True)


@needs_model
@pytest.mark.slow
def test_dask_workers_fetch_their_own_s3_logs(inputs: dict[str, Path], s3: Any, tmp_path: Path,
                                              tmpdir_for_fetch: Path) -> None:
    urls = [_put(s3, inputs["log"], "w/drive.mcap"), _put(s3, inputs["other"], "w/other.mcap")]
    local = validate([LogInput((inputs["log"],)), LogInput((inputs["other"],))], inputs["map"],
                     tmp_path / "local" / "r", store=tmp_path / "local" / "store")
    dist = validate(expand_logs([f"s3://{s3.bucket}/w/*.mcap"]), inputs["map"], tmp_path / "dist" / "r",
                    store=tmp_path / "dist" / "store", workers=2)  # worker processes: the environment's endpoint
    assert sorted(dist.processed) == ["drive.mcap", "other.mcap"]
    assert [lg["path"] for lg in json.loads((dist.out_dir / "summary.json").read_text())["inputs"]["logs"]] == \
        [[u] for u in urls]
    assert _frames(dist) == _frames(local) and _findings(dist) == _findings(local)
    assert list(tmpdir_for_fetch.glob("mapcheck-fetch-*")) == []
