from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np
import pytest

from mapcheck.detect.bins import BIN_EDGES_M, bin_index, segment_range_m
from mapcheck.detect.segments import Segment, segments_to_array
from mapcheck.errors import InputError
from mapcheck.evaluation.metrics import BinScores, RangeBinnedMetrics, dumps, format_table
from mapcheck.evaluation.paper import PAPER_TABLES, paper_table


def across(x: float, half: float = 2.0, dx: float = 0.0) -> Segment:
    """A stop line across the road x metres ahead (from y=-half to +half), shifted by dx."""
    return Segment([x + dx, -half], [x + dx, half], frame="ego")


def test_segment_range_is_distance_to_closest_point() -> None:
    arr = segments_to_array(
        [
            across(5.0),  # interior closest point
            Segment([3.0, 4.0], [3.0, 10.0]),  # endpoint closest: (3, 4) -> 5
            Segment([-1.0, -1.0], [1.0, 1.0]),  # passes through the ego origin
            Segment([6.0, 8.0], [6.0, 8.0]),  # degenerate
            Segment([-30.0, 0.0], [-20.0, 0.0]),  # behind
        ]
    )
    np.testing.assert_allclose(segment_range_m(arr), [5.0, 5.0, 0.0, 10.0, 20.0])
    assert segment_range_m(np.zeros((0, 2, 2))).shape == (0,)


def test_bin_index_edges() -> None:
    r = np.array([0.0, 9.999, 10.0, 25.0, 49.99, 50.0, 80.0, -1.0])
    assert bin_index(r).tolist() == [0, 0, 1, 2, 4, -1, -1, -1]


def hand_metrics() -> RangeBinnedMetrics:
    m = RangeBinnedMetrics()
    # frame 1: GT at 5, 15, 45 and 55 m; matches at 5 (0.1 m off), 15 (0.3 m off) and 55 (out of bins);
    # false alarms at 25 m (counted) and 60 m (beyond the bins: not counted)
    # (C at 45 m sits beside the road and the false alarms at y < -7 m so that nothing overlaps by accident)
    gt1 = [across(5.0), across(15.0), Segment([45.0, 3.0], [45.0, 6.0]), across(55.0)]
    fa25, fa60 = Segment([25.0, -9.0], [25.0, -7.0]), Segment([60.0, -9.0], [60.0, -7.0])
    pred1 = [across(15.0, dx=0.3), fa25, across(5.0, dx=0.1), fa60, across(55.0, dx=-0.2)]
    r = m.add_frame(gt1, pred1)
    assert (r.n_pos, r.n_neg) == (3, 2)
    # frame 2: a duplicate pair on one GT at 5 m: one TP (the nearer, 0.2 m), one FP in the 0-10 bin
    m.add_frame([across(5.0)], [across(5.0, dx=0.5), across(5.0, dx=0.2)])
    return m


def test_metric_arithmetic_against_hand_counts() -> None:
    m = hand_metrics()
    assert m.n_gt.tolist() == [2, 1, 0, 0, 1]
    assert m.n_tp.tolist() == [2, 1, 0, 0, 0]
    assert m.n_fp.tolist() == [1, 0, 1, 0, 0]
    assert m.n_pred.tolist() == [3, 1, 1, 0, 0]
    np.testing.assert_allclose(m.e_total_m, [0.3, 0.3, 0.0, 0.0, 0.0])
    assert m.n_frames == 2
    b0, b1, b2, b3, b4 = m.bins()
    assert b0.precision == pytest.approx(2 / 3) and b0.recall == pytest.approx(1.0)
    assert b0.f1 == pytest.approx(0.8) and b0.mae_m == pytest.approx(0.15)
    assert (b1.precision, b1.recall, b1.f1) == (1.0, 1.0, 1.0) and b1.mae_m == pytest.approx(0.3)
    assert (b2.precision, b2.recall, b2.f1, b2.mae_m) == (0.0, None, None, None)
    assert (b3.precision, b3.recall, b3.f1, b3.mae_m, b3.n_gt, b3.n_pred) == (None, None, None, None, 0, 0)
    assert (b4.precision, b4.recall, b4.f1, b4.mae_m) == (None, 0.0, None, None)


def test_unbounded_distance_matches_far_parallel_lines() -> None:
    # Algorithm 1 has no distance limit: an overlapping, aligned prediction 20 m away is a match
    m = RangeBinnedMetrics()
    m.add_frame([across(45.0)], [across(25.0)])
    assert m.n_tp.tolist() == [0, 0, 0, 0, 1] and m.e_total_m[4] == pytest.approx(20.0)
    bounded = RangeBinnedMetrics()
    bounded.add_frame([across(45.0)], [across(25.0)], max_dist_m=2.0)
    assert bounded.n_tp.tolist() == [0] * 5 and bounded.n_fp.tolist() == [0, 0, 1, 0, 0]


def test_f1_is_zero_when_nothing_matches() -> None:
    m = RangeBinnedMetrics()
    m.add_frame([across(5.0)], [Segment([5.0, 6.0], [5.0, 8.0])])  # beside the GT: no overlap, range 7.8 m
    b0 = m.bins()[0]
    assert (b0.precision, b0.recall, b0.f1) == (0.0, 0.0, 0.0)


def test_to_json_shape() -> None:
    data = hand_metrics().to_json(model="default", logs=["a.mcap"])
    assert set(data) == {"bins", "model", "logs"}
    assert len(data["bins"]) == 5
    first = data["bins"][0]
    assert list(first) == ["range_m", "precision", "recall", "f1", "mae_m", "n_gt", "n_pred"]
    assert first["range_m"] == [0, 10]
    assert [b["range_m"] for b in data["bins"]][-1] == [40, 50]
    text = dumps(data)
    back = json.loads(text)
    assert back["bins"][3]["precision"] is None  # null where undefined
    assert back["bins"][0]["n_pred"] == 3
    assert 0.0 <= back["bins"][0]["precision"] <= 1.0  # fractions, not percent


def test_merge_equals_one_accumulator() -> None:
    one = RangeBinnedMetrics()
    a, b = RangeBinnedMetrics(), RangeBinnedMetrics()
    frames = [
        ([across(5.0), across(35.0)], [across(5.0, dx=0.2)]),
        ([across(12.0)], [across(12.0, dx=-0.1), across(41.0)]),
        ([], [across(3.0)]),
    ]
    for k, (g, p) in enumerate(frames):
        one.add_frame(g, p)
        (a if k < 2 else b).add_frame(g, p)
    merged = a.merge(b)
    assert merged.counts() == one.counts()
    assert a.n_frames == 2 and b.n_frames == 1  # inputs unchanged
    with pytest.raises(InputError):
        a.merge(RangeBinnedMetrics((0.0, 25.0, 50.0)))


def test_counts_roundtrip_and_validation() -> None:
    m = hand_metrics()
    back = RangeBinnedMetrics.from_counts(json.loads(json.dumps(m.counts())))
    assert back.counts() == m.counts()
    assert back.to_json() == m.to_json()
    bad = m.counts()
    bad["n_gt"] = [1, 2]
    with pytest.raises(InputError):
        RangeBinnedMetrics.from_counts(bad)
    with pytest.raises(InputError):
        RangeBinnedMetrics((0.0, 10.0, 5.0))


def test_add_frame_needs_ego_frame() -> None:
    with pytest.raises(InputError):
        RangeBinnedMetrics().add_frame([Segment([0, 0], [1, 0], frame="map")], [])


def test_deterministic() -> None:
    assert hand_metrics().to_json() == hand_metrics().to_json()


def test_format_table_layout() -> None:
    m = hand_metrics()
    text = format_table({"S+E+D": PAPER_TABLES["joint_learning"]["S+E+D"], "ours": m.bins()})
    lines = text.splitlines()
    assert lines[0].startswith("Distance") and "0-10 m" in lines[0] and "40-50 m" in lines[0]
    assert lines[1].replace("|", " ").split() == ["Pr.", "Rec.", "F1", "MAE"] * 5
    paper_row = lines[3].replace("|", " ").split()
    assert paper_row[:5] == ["S+E+D", "94.1", "79.4", "86.1", "0.26"]
    ours = lines[4].replace("|", " ").split()
    assert ours[:5] == ["ours", "66.7", "100.0", "80.0", "0.15"]
    assert ours[9:13] == ["0.0", "-", "-", "-"]  # 20-30 m: P = 0, the rest undefined
    assert m.format_table("x").splitlines()[3].startswith("x ")
    loo = paper_table("leave_one_out").splitlines()
    assert loo[1].replace("|", " ").split() == ["F1", "MAE"] * 5
    assert loo[3].replace("|", " ").split()[:3] == ["all-ELE", "80.4", "0.32"]
    with pytest.raises(InputError):
        paper_table("nope")
    with pytest.raises(InputError):
        format_table({"short": m.bins()[:2]})


def test_paper_tables_sanity() -> None:
    assert set(PAPER_TABLES) == {"joint_learning", "single_sensor", "leave_one_out"}
    assert list(PAPER_TABLES["joint_learning"]) == ["S", "S+E", "S+D", "S+E+D"]
    assert list(PAPER_TABLES["single_sensor"]) == ["GM-only", "LI-only"]
    assert list(PAPER_TABLES["leave_one_out"]) == ["all-ELE", "all-LI", "all-GM", "all-OCC", "all-SEM", "all-TH"]
    sed = PAPER_TABLES["joint_learning"]["S+E+D"]
    # the text: 86.1 % F1 with 0.26 m MAE close range, 60.3 % F1 with 0.54 m MAE at 50 m
    assert (sed[0].f1, sed[0].mae_m, sed[4].f1, sed[4].mae_m) == (0.861, 0.26, 0.603, 0.54)
    off = set()
    for rows in PAPER_TABLES.values():
        for name, bins in rows.items():
            assert [b.range_m for b in bins] == list(zip(BIN_EDGES_M[:-1], BIN_EDGES_M[1:], strict=True))
            for b in bins:
                assert b.f1 is not None and 0 < b.f1 < 1 and b.mae_m is not None and 0 < b.mae_m < 2
                if b.precision is not None and b.recall is not None:
                    if abs(2 * b.precision * b.recall / (b.precision + b.recall) - b.f1) > 0.005:
                        off.add((name, b.range_m[0]))
    # the paper's F1 is not 2PR/(P+R) of its own P and R in these cells (docs/evaluation.md); all others agree
    assert off == {("S+D", 40.0), ("S+E+D", 40.0), ("LI-only", 20.0)}


def _paper_path() -> Path:
    env = os.environ.get("MAPCHECK_PAPER")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[1].parent / "shared/paper/holistic_grid_fusion_stop_line_estimation.tex"


def _tex_rows(tex: str, label: str) -> dict[str, list[float]]:
    body = tex[: tex.index(f"\\label{{table:{label}}}")]
    body = body[body.rindex("\\begin{tabular}") :]
    rows: dict[str, list[float]] = {}
    for line in body.splitlines():
        m = re.match(r"\s*([A-Za-z+\-]+)\s*&(.*)\\\\", line)
        if not m or m.group(1) == "Distance":
            continue
        cells = [re.sub(r"\\textbf\{([^}]*)\}", r"\1", c).strip() for c in m.group(2).split("&")]
        rows[m.group(1)] = [float(c) for c in cells if c]
    return rows


def test_paper_tables_match_the_tex() -> None:
    path = _paper_path()
    if not path.is_file():
        pytest.skip(f"paper source not found at {path}")
    tex = path.read_text(encoding="utf-8")
    for key, label in [("joint_learning", "method_ablation"), ("single_sensor", "singlesensor"),
                       ("leave_one_out", "leave_one_out")]:  # fmt: skip
        tex_rows = _tex_rows(tex, label)
        assert list(tex_rows) == list(PAPER_TABLES[key])
        for name, bins in PAPER_TABLES[key].items():
            ours: list[float] = []
            for b in bins:
                vals = (b.precision, b.recall, b.f1, b.mae_m) if key != "leave_one_out" else (b.f1, b.mae_m)
                ours += [round(100 * v, 1) if v is not None and i < len(vals) - 1 else v for i, v in enumerate(vals)]
            assert ours == pytest.approx(tex_rows[name], abs=1e-9), name


def test_binscores_is_a_value() -> None:
    assert BinScores((0.0, 10.0), 0.5, 0.5, 0.5, 0.1) == BinScores((0.0, 10.0), 0.5, 0.5, 0.5, 0.1)
