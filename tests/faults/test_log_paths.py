"""Fault: log paths with a ``+`` in their name (``+`` otherwise joins the files of a split log)."""

from __future__ import annotations

from pathlib import Path

import pytest

from mapcheck.errors import InputNotFoundError
from mapcheck.validate.inputs import expand_logs


def _touch(*paths: Path) -> None:
    for p in paths:
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(b"x")


def test_an_existing_path_with_a_plus_is_one_log(tmp_path: Path) -> None:
    log = tmp_path / "run+1.mcap"
    _touch(log)
    assert [lg.paths for lg in expand_logs([str(log)])] == [(log,)]


def test_an_existing_folder_with_a_plus_is_one_log(tmp_path: Path) -> None:
    bag = tmp_path / "2024-05-01+night"
    bag.mkdir()
    assert [lg.paths for lg in expand_logs([str(bag)])] == [(bag,)]


def test_escaped_plus_is_a_literal_plus_in_split_files(tmp_path: Path) -> None:
    a, b = tmp_path / "p+1.mcap", tmp_path / "p+2.mcap"
    _touch(a, b)
    spec = f"{tmp_path}/p\\+1.mcap+{tmp_path}/p\\+2.mcap"
    assert [lg.paths for lg in expand_logs([spec])] == [(a, b)]


def test_escaped_plus_in_a_glob(tmp_path: Path) -> None:
    a, b, other = tmp_path / "p+1.mcap", tmp_path / "p+2.mcap", tmp_path / "q.mcap"
    _touch(a, b, other)
    assert [lg.paths for lg in expand_logs([f"{tmp_path}/p\\+*.mcap"])] == [(a,), (b,)]


def test_plain_plus_still_joins_split_files(tmp_path: Path) -> None:
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    _touch(a, b)
    logs = expand_logs([f"{a}+{b}"])
    assert [lg.paths for lg in logs] == [(a, b)]
    assert logs[0].name == "a.mcap (+1)"


def test_plus_paths_in_a_list_file(tmp_path: Path) -> None:
    a, b, c = tmp_path / "x+y.mcap", tmp_path / "s1.mcap", tmp_path / "s2.mcap"
    _touch(a, b, c)
    listing = tmp_path / "logs.txt"
    listing.write_text(f"# tonight\n{a}\n{b}+{c}\n")
    assert [lg.paths for lg in expand_logs([f"@{listing}"])] == [(a,), (b, c)]


def test_a_missing_part_says_how_to_write_a_literal_plus(tmp_path: Path) -> None:
    with pytest.raises(InputNotFoundError) as err:
        expand_logs([f"{tmp_path}/run+1.mcap"])
    msg = str(err.value)
    assert f"{tmp_path}/run" in msg and "\\+" in msg and "\n" not in msg
