"""Fault 3: a rosbag2 folder's duration comes from its messages, not metadata.yaml; broken YAML is one line."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from mapcheck.cli import main
from mapcheck.errors import LogError
from mapcheck.logs.replay import open_log
from tests.logs.helpers import DT_NS, T0_NS, write_log

N = 10


@pytest.mark.parametrize("fmt", ["mcap", "sqlite3"])
def test_duration_from_messages_not_metadata(tmp_path: Path, fmt: str) -> None:
    bag = write_log(tmp_path / f"bag_{fmt}", fmt, n=N)
    meta = bag / "metadata.yaml"
    text = meta.read_text()
    lying = re.sub(r"(duration:\n\s+nanoseconds: )\d+", r"\g<1>100000000000000000000000", text)  # 1e14 s
    lying = re.sub(r"(message_count: )\d+", r"\g<1>999999", lying)
    assert lying != text
    meta.write_text(lying)
    with open_log(bag) as r:
        assert r.duration_s == pytest.approx((N - 1) * DT_NS / 1e9, abs=1e-6)
        assert r.start_ns == T0_NS
        assert r.counts["/sensing/lidar/points"] == N
        info = r.summary()
    assert info["duration_s"] < 1.0
    assert info["topics"]["/sensing/lidar/points"]["rate_hz"] == pytest.approx(N / ((N - 1) * DT_NS / 1e9), rel=1e-3)


def test_broken_metadata_is_a_one_line_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = write_log(tmp_path / "bag", "mcap", n=3)
    meta = bag / "metadata.yaml"
    meta.write_text(meta.read_text().replace("topics_with_message_count:", "topics_with_message_count: [\n  - : x"))
    with pytest.raises(LogError) as err:
        open_log(bag)
    assert "\n" not in str(err.value) and "metadata.yaml" in str(err.value)
    assert main(["inspect", str(bag)]) == 2
    stderr = capsys.readouterr().err
    assert stderr.startswith("mapcheck: error: ") and stderr.count("\n") == 1, stderr
