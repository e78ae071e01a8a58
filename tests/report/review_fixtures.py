"""The crossing fixture's findings (moved, missing, new, confirmed, unobserved) for the review and browser tests."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mapcheck.changes import EvidenceAccumulator, FrameDetections, decide
from mapcheck.changes.findings import Finding
from mapcheck.grid.spec import GridSpec
from mapcheck.hdmap import HDMap, load_map
from mapcheck.report.gpkg import GpkgExtras

from ..changes.test_decide import _frames
from ..hdmap.osm_fixtures import OsmBuilder, crossing


@dataclass(frozen=True)
class Crossing:
    """Findings on the crossing, its map (a crosswalk west of the centre) and the drives' frames."""

    findings: list[Finding]
    hdmap: HDMap
    frames: list[FrameDetections]
    ids: dict[str, int]

    def extras(self) -> GpkgExtras:
        """The drives' detections and ego tracks, as validate passes them to the report."""
        tracks: dict[str, list[tuple[float, float]]] = {}
        for f in self.frames:
            tracks.setdefault(f.log, []).append((f.map_T_ego.x_m, f.map_T_ego.y_m))
        return GpkgExtras([(f.log, f.stamp_ns, s.as_array()) for f in self.frames for s in f.detections],
                          {log: np.array(xy) for log, xy in tracks.items()})

    def finding_id(self, kind: str) -> str:
        """The finding id (history key) of the one finding of ``kind``."""
        f = next(f for f in self.findings if f.finding == kind)
        if f.stop_line_id is not None:
            return f"line:{f.stop_line_id}"
        assert f.observed_xy_m is not None
        cx, cy = np.round(f.observed_xy_m.mean(axis=0), 2)
        return f"new:{cx:.1f},{cy:.1f}"


def crossing_findings(tmp: Path) -> Crossing:
    """Line 1 moved 2 m, line 2 gone, a new line at x = -30 m; the far line unobserved."""
    b = OsmBuilder()
    ids = crossing(b)
    walk = (b.way([(-14.0, -4.0), (-14.0, 4.0)]), b.way([(-11.0, -4.0), (-11.0, 4.0)]))
    b.relation([("way", "left", walk[0]), ("way", "right", walk[1])], type="lanelet", subtype="crosswalk")
    tmp.mkdir(parents=True, exist_ok=True)
    hd = load_map(b.write(tmp / "m.osm"), origin="49.0,8.4")
    lines = {k: hd.stop_lines[ids[f"stop{k}"]].xy_m for k in range(4)}
    truth = [lines[0], lines[1] + np.array([0.0, -2.0]), lines[3], np.array([[-30.0, -3.5], [-30.0, 0.0]])]
    frames = _frames(truth, seed=1)
    acc = EvidenceAccumulator(hd, GridSpec())
    acc.add_frames(frames)
    return Crossing(decide(acc), hd, frames, ids)
