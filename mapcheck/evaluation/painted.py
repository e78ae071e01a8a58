"""Ground truth of the painted-line protocol: a map's stop lines merged into the lines of paint they draw.

Per-lane stop lines touching end to end and stacked near-duplicates are one painted line
(``mapcheck.detect.painted`` groups them); it is scored as one line, placed on the union's centre line. The
merge runs once per map in the map frame; each frame clips the painted lines to the grid as the one-to-one
protocol clips the map's lines. Where a simulated world's truth (``world.json`` beside the map) gives the
paint's visibility, painted lines whose every member is fainter than ``FAINT_VISIBILITY`` are faint.
"""

from __future__ import annotations

import json
from collections.abc import Hashable, Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np
from shapely.geometry import LineString, box

from mapcheck.detect.painted import group_line, painted_groups
from mapcheck.detect.segments import Segment
from mapcheck.errors import MapcheckError
from mapcheck.geo import SE2
from mapcheck.grid.spec import GridSpec
from mapcheck.hdmap import HDMap
from mapcheck.typing import FloatArray

FAINT_VISIBILITY = 0.3  # worn paint below this visibility (the simulator's scale, 0-1) is scored apart
TRUTH_MATCH_M = 1.0  # a world's stop line is the map's when their midpoints are this close


class PaintedLine(NamedTuple):
    """One line of paint: its (2, 2) map-frame chord and the ids of the map stop lines that draw it."""

    xy_m: FloatArray
    members: tuple[int, ...]

    @property
    def id(self) -> int:
        """The smallest member id."""
        return self.members[0]


def chords(hdmap: HDMap) -> tuple[list[int], FloatArray]:
    """Stop-line ids (sorted) and their (N, 2, 2) first-to-last chords in the map frame."""
    ids = sorted(hdmap.stop_lines)
    return ids, np.array([hdmap.stop_lines[i].xy_m[[0, -1]] for i in ids], dtype=np.float64).reshape(-1, 2, 2)


def painted_lines(hdmap: HDMap) -> list[PaintedLine]:
    """The map's painted lines, by smallest member id; a line that joins no other is its own painted line."""
    ids, segs = chords(hdmap)
    groups = painted_groups(segs)
    out = []
    for mem in groups.members:
        xy = segs[mem[0]].copy() if len(mem) == 1 else group_line(segs, mem)
        out.append(PaintedLine(xy, tuple(ids[k] for k in mem)))
    return out


def clip_lines_ego(
    lines: Sequence[tuple[Hashable, FloatArray]], map_T_ego: SE2, spec: GridSpec, min_length_m: float = 0.5
) -> tuple[list[Segment], list[Hashable]]:
    """(id, (2, 2) map-frame chord) lines in the ego frame, clipped to the grid: the segments and their ids.

    Pieces shorter than ``min_length_m`` are dropped.
    """
    ego_T_map = map_T_ego.inverse()
    rect = box(-spec.behind_m, -spec.side_m, spec.ahead_m, spec.side_m)
    segs: list[Segment] = []
    keep: list[Hashable] = []
    for key, chord in lines:
        piece = LineString(ego_T_map.apply(chord)).intersection(rect)
        if piece.is_empty or piece.length < min_length_m or piece.geom_type != "LineString":
            continue
        c = np.asarray(piece.coords)
        segs.append(Segment(c[0], c[-1], frame="ego"))
        keep.append(key)
    return segs, keep


def line_visibility(hdmap: HDMap) -> dict[int, float] | None:
    """Paint visibility per map stop line from the simulated world's truth beside the map file.

    None when there is no readable ``world.json`` next to the map. A line is listed only when the world has a
    stop line of its id whose midpoint lies within ``TRUTH_MATCH_M`` of the map line's (so a stale map's moved
    lines are not given the truth of their old place).
    """
    path = Path(hdmap.source).parent / "world.json"
    if not hdmap.source or not path.is_file():
        return None
    from mapcheck.sim.world import World  # the world file's parser, only where one is present

    try:
        world = World.from_json(json.loads(path.read_text(encoding="utf-8")), str(path))
    except (MapcheckError, ValueError, OSError):
        return None
    out = {}
    for t in world.stop_lines_truth:
        sl = hdmap.stop_lines.get(t.id)
        if sl is None or len(t.xy_m) < 2:
            continue
        if float(np.hypot(*(t.xy_m[[0, -1]].mean(axis=0) - sl.xy_m[[0, -1]].mean(axis=0)))) <= TRUTH_MATCH_M:
            out[t.id] = float(t.visibility)
    return out


def is_faint(members: Sequence[int], visibility: dict[int, float], threshold: float = FAINT_VISIBILITY) -> bool:
    """True when every member's paint is known and fainter than ``threshold``."""
    return all(m in visibility and visibility[m] < threshold for m in members)
