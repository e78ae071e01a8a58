"""coverage.geojson: for every unobserved line, the approach, the range and the passes that would decide it."""

from __future__ import annotations

import math

import numpy as np

from mapcheck.changes.evidence import DetectionRates
from mapcheck.changes.findings import DecisionParams, Finding
from mapcheck.changes.posterior import posterior
from mapcheck.geo import MapFrame
from mapcheck.hdmap.model import HDMap, StopLine
from mapcheck.report.coverage import coverage_collection, views_needed


def test_views_needed_reach_the_decision_threshold_and_no_fewer() -> None:
    rates = DetectionRates()
    p = DecisionParams().decide_p
    for b in range(5):
        confirm, gone = views_needed(rates, b, p)
        r = rates.recall[b]
        f = rates.false_rate[b]
        llr = confirm * math.log(r / f)
        assert llr >= math.log(p / (1 - p)) > (confirm - 1) * math.log(r / f)
        assert gone * math.log((1 - f) / (1 - r)) >= math.log(p / (1 - p))
    # the decision rule agrees: that many detections in the best bin read as present (worn paint aside)
    best = max(range(5), key=lambda b: rates.recall[b])
    n = views_needed(rates, best, p)[0]
    assert posterior([best] * n, [True] * n, rates, worn=False) >= p


def test_unobserved_lines_become_places_to_drive() -> None:
    frame = MapFrame.transverse_mercator(49.0, 8.4)
    xy = np.array([[10.0, 0.0], [10.0, 3.5]])
    sl = StopLine(5, xy, heading_rad=math.pi / 2)  # driving north
    hd = HDMap("m.osm", frame, {5: sl, 6: StopLine(6, xy + 20.0)}, {}, {}, {})
    un = Finding(finding="unobserved", stop_line_id=5, intersection_id="int-5", confidence=0.0, observations=1,
                 detections=0, map_xy_m=xy, observed_xy_m=None, note="too few observations")
    ok = Finding(finding="confirmed", stop_line_id=6, intersection_id="int-5", confidence=0.99, observations=9,
                 detections=9, map_xy_m=xy + 20.0, observed_xy_m=xy + 20.0)
    fc = coverage_collection([un, ok], hd, frame, DetectionRates(), DecisionParams(), 1.0)
    assert [f["properties"]["stop_line_id"] for f in fc["features"]] == [5]
    props = fc["features"][0]["properties"]
    assert props["approach_heading_deg"] == 0.0 and props["range_m"] == [0.0, 10.0]
    assert props["views_needed"] >= 2 and props["passes_needed"] == math.ceil(props["views_needed"] / 1)
    lon, lat = fc["features"][0]["geometry"]["coordinates"][0]
    assert abs(lon - 8.4) < 0.01 and abs(lat - 49.0) < 0.01
