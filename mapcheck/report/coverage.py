"""coverage.geojson: what would decide each map line still unobserved or inconclusive, so a team can route cars.

For each such line: the approach to drive (the driving direction of the lanelets it stops, as a compass heading),
the range bin where the model sees it best (the highest recall), and how many more views in that bin would reach
the decision threshold either way. A view of intact paint in bin b is a detection with probability recall[b] and
adds log(recall[b] / false_rate[b]) to the log-likelihood ratio; a miss of absent paint adds
log((1 - false_rate[b]) / (1 - recall[b])). Views needed = ceil(log(p / (1 - p)) / that step) for the decision
probability p, less what the line already has; passes = ceil(views / views per pass), a pass seeing the bin's
10 m at ``PASS_SPEED_MPS`` and the inference rate.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from mapcheck.changes.evidence import DetectionRates
from mapcheck.changes.findings import DecisionParams, Finding
from mapcheck.detect.bins import BIN_EDGES_M
from mapcheck.geo import MapFrame
from mapcheck.hdmap.model import HDMap

PASS_SPEED_MPS = 8.0  # a car approaching a junction


def _heading_deg(hdmap: HDMap, sid: int) -> float | None:
    """Compass heading (degrees clockwise from north) of the driving direction at the line, None when unknown."""
    sl = hdmap.stop_lines[sid]
    yaw = sl.heading_rad
    if not math.isfinite(yaw):
        lts = [hdmap.lanelets[i] for i in sl.lanelet_ids if i in hdmap.lanelets]
        if not lts:
            return None
        yaw = lts[0].heading_end_rad
    return round((90.0 - math.degrees(yaw)) % 360.0, 1)


def views_needed(rates: DetectionRates, b: int, p: float) -> tuple[int, int]:
    """(views to confirm intact paint, views to call it gone) in range bin ``b`` for decision probability ``p``."""
    r = min(max(rates.recall[b], 1e-3), 1 - 1e-3)
    f = min(max(rates.false_rate[b], 1e-3), r - 1e-6)
    target = math.log(p / (1.0 - p))
    return math.ceil(target / math.log(r / f)), math.ceil(target / math.log((1 - f) / (1 - r)))


def coverage_collection(
    findings: Sequence[Finding],
    hdmap: HDMap,
    frame: MapFrame,
    rates: DetectionRates,
    params: DecisionParams,
    inference_hz: float,
) -> dict[str, Any]:
    """The FeatureCollection (WGS84) of the places that need more passes."""
    best = max(range(len(rates.recall)), key=lambda b: rates.recall[b])
    lo, hi = BIN_EDGES_M[best], BIN_EDGES_M[best + 1]
    per_pass = max(1, math.floor((hi - lo) / PASS_SPEED_MPS * inference_hz))
    confirm, gone = views_needed(rates, best, params.decide_p)
    feats = []
    for f in findings:
        if f.finding != "unobserved" or f.stop_line_id is None or f.stop_line_id not in hdmap.stop_lines:
            continue
        need = max(params.min_observations - f.observations, max(confirm, gone) - f.observations, 1)
        coords = frame.to_wgs84(hdmap.stop_lines[f.stop_line_id].xy_m).round(7).tolist()
        feats.append({
            "type": "Feature",
            "geometry": {"type": "LineString", "coordinates": coords},
            "properties": {
                "stop_line_id": f.stop_line_id,
                "intersection_id": f.intersection_id,
                "why": f.note or "unobserved",
                "observations": f.observations,
                "approach_heading_deg": _heading_deg(hdmap, f.stop_line_id),
                "range_m": [lo, hi],
                "views_to_confirm": confirm,
                "views_to_call_missing": gone,
                "views_needed": need,
                "passes_needed": math.ceil(need / per_pass),
            },
        })
    return {"type": "FeatureCollection", "features": feats}
