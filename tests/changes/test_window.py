"""Decisions over a window of nights: one night is decide(); newer nights win where they disagree with older ones."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from mapcheck.changes import EvidenceAccumulator, FrameDetections, decide
from mapcheck.changes.findings import night_of_ns
from mapcheck.changes.window import decide_over_nights, merged
from mapcheck.grid.spec import GridSpec
from mapcheck.hdmap import HDMap, load_map

from ..hdmap.osm_fixtures import OsmBuilder, crossing
from .test_decide import _frames

DAY_NS = 86_400 * 10**9
NIGHT0_NS = 1_700_000_000 * 10**9


@pytest.fixture()
def scene(tmp_path: Path) -> tuple[HDMap, dict[str, int]]:
    b = OsmBuilder()
    ids = crossing(b)
    return load_map(b.write(tmp_path / "m.osm"), origin="49.0,8.4"), ids


def _night(hdmap: HDMap, truth: list[np.ndarray], k: int, seed: int) -> tuple[str, EvidenceAccumulator]:
    frames = [replace(f, log=f"n{k}-{f.log}", stamp_ns=f.stamp_ns + NIGHT0_NS + k * DAY_NS)
              for f in _frames(truth, seed=seed)]
    acc = EvidenceAccumulator(hdmap, GridSpec())
    acc.add_frames(frames)
    return night_of_ns(frames[0].stamp_ns), acc


def _plain(findings: list) -> list:  # type: ignore[type-arg]
    """Findings as comparable tuples (arrays as lists), ``first_appeared`` left out."""
    out = []
    for f in findings:
        d = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in vars(f).items() if k != "first_appeared"}
        out.append(tuple(sorted(d.items())))
    return out


def _by_id(findings: list) -> dict:  # type: ignore[type-arg]
    return {f.stop_line_id: f for f in findings}


def test_one_night_decides_as_decide(scene: tuple[HDMap, dict[str, int]]) -> None:
    hdmap, ids = scene
    lines = [hdmap.stop_lines[ids[f"stop{k}"]].xy_m for k in range(4)]
    night = _night(hdmap, [lines[0], lines[1] + [0.0, -2.0], lines[3]], 0, seed=1)
    plain = decide(night[1])
    windowed = decide_over_nights([night])
    assert _plain(windowed) == _plain(plain)
    assert {f.first_appeared for f in windowed if f.finding in ("moved", "missing")} == {night[0]}


def test_merged_nights_decide_as_one_accumulation(scene: tuple[HDMap, dict[str, int]]) -> None:
    hdmap, ids = scene
    lines = [hdmap.stop_lines[ids[f"stop{k}"]].xy_m for k in range(4)]
    a, b = _night(hdmap, lines, 0, seed=4), _night(hdmap, lines[:3], 1, seed=5)
    both = EvidenceAccumulator(hdmap, GridSpec())
    for k, seed, truth in ((0, 4, lines), (1, 5, lines[:3])):
        both.add_frames([replace(f, log=f"n{k}-{f.log}", stamp_ns=f.stamp_ns + NIGHT0_NS + k * DAY_NS)
                         for f in _frames(truth, seed=seed)])
    one = merged([a[1], b[1]])
    assert len(one.poses) == len(both.poses)
    assert _plain(decide(one)) == _plain(decide(both))


def test_a_line_removed_after_confirmed_nights_is_missing_from_the_night_it_went(
    scene: tuple[HDMap, dict[str, int]],
) -> None:
    hdmap, ids = scene
    lines = [hdmap.stop_lines[ids[f"stop{k}"]].xy_m for k in range(4)]
    before = [_night(hdmap, lines, k, seed=10 + k) for k in range(4)]  # four nights with every line painted
    after = [_night(hdmap, [lines[0], lines[1], lines[3]], k, seed=10 + k) for k in range(4, 6)]  # stop2 gone
    nights = before + after
    pooled = _by_id(decide(merged([a for _, a in nights])))
    assert pooled[ids["stop2"]].finding != "missing"  # the old nights outvote the new ones when simply pooled
    f = _by_id(decide_over_nights(nights))[ids["stop2"]]
    assert f.finding == "missing"
    assert f.first_appeared == after[0][0]
    assert _by_id(decide_over_nights(nights))[ids["stop0"]].finding == "confirmed"


def test_a_line_painted_last_night_is_new_from_that_night(scene: tuple[HDMap, dict[str, int]]) -> None:
    hdmap, ids = scene
    lines = [hdmap.stop_lines[ids[f"stop{k}"]].xy_m for k in range(4)]
    new_line = np.array([[-30.0, -3.5], [-30.0, 0.0]])
    nights = [_night(hdmap, lines, k, seed=20 + k) for k in range(5)]
    nights.append(_night(hdmap, [*lines, new_line], 5, seed=25))
    news = [f for f in decide_over_nights(nights) if f.finding == "new"]
    assert len(news) == 1
    assert news[0].first_appeared == nights[-1][0]
    assert news[0].observed_xy_m is not None
    assert np.abs(news[0].observed_xy_m.mean(axis=0) - new_line.mean(axis=0)).max() < 0.3


def test_a_new_line_gone_again_is_not_reported(scene: tuple[HDMap, dict[str, int]]) -> None:
    hdmap, ids = scene
    lines = [hdmap.stop_lines[ids[f"stop{k}"]].xy_m for k in range(4)]
    new_line = np.array([[-30.0, -3.5], [-30.0, 0.0]])
    nights = [_night(hdmap, [*lines, new_line], 0, seed=30)]
    nights += [_night(hdmap, lines, k, seed=30 + k) for k in range(1, 3)]
    assert not [f for f in decide_over_nights(nights) if f.finding == "new"]
    assert [f for f in decide_over_nights(nights[:1]) if f.finding == "new"]


def test_undecisive_single_nights_pool_over_the_window(scene: tuple[HDMap, dict[str, int]]) -> None:
    hdmap, ids = scene
    lines = [hdmap.stop_lines[ids[f"stop{k}"]].xy_m for k in range(4)]
    nights = []
    for k in range(4):  # each night a few frames only: none decides alone
        name, acc = _night(hdmap, lines, k, seed=40 + k)
        small = EvidenceAccumulator(hdmap, GridSpec())
        frames = sorted({(lg, s) for lg, s, _ in acc.poses})
        keep = set(frames[k::12])
        small.add_frames([FrameDetections(lg, s, pose, tuple()) for lg, s, pose in acc.poses if (lg, s) in keep])
        nights.append((name, small))
    singles = [_by_id(decide(a))[ids["stop0"]].finding for _, a in nights]
    pooled = _by_id(decide(merged([a for _, a in nights])))[ids["stop0"]]
    assert _by_id(decide_over_nights(nights))[ids["stop0"]].finding == pooled.finding
    assert pooled.observations == sum(len(a.observations[ids["stop0"]]) for _, a in nights)
    assert set(singles) <= {"unobserved", pooled.finding}


@pytest.mark.parametrize(("spec", "seconds"), [("14d", 14 * 86400.0), ("36h", 36 * 3600.0), ("0", 0.0),
                                               ("1.5d", 1.5 * 86400.0)])
def test_window_specs(spec: str, seconds: float) -> None:
    from mapcheck.validate.window import parse_window

    assert parse_window(spec) == seconds


def test_bad_window_is_one_line_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from mapcheck.cli import main

    m = tmp_path / "m.osm"
    m.write_text("<osm/>")
    assert main(["validate", str(m), "--map", str(m), "--window", "two weeks", "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--window" in err[0]
    assert not (tmp_path / "r").exists()
