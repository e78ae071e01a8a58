"""Decisions over a window of nights, newer evidence winning where old and new disagree.

The evidence of each night (the logs of one UTC date of log time) is accumulated apart. A map line is decided
over the nights since the last night whose own evidence decisively contradicts the newest decisive night (the
map or the street changed in between): e.g. nights that confirm a line, then nights that find it missing, give
"missing" from the later nights alone. With no night decisive on its own, all nights of the window decide
together. A new line is tested over the nights since about its first detection (from the nearest of the suffix
starts 0, N-8, N-4, N-2, N-1 at or before it, so a line painted last week is not diluted by the weeks before and
the cost grows with log N decisions), and is dropped when the nights after its last detection looked at its
place often enough to say it is gone. Each change says the night it first appeared (``Finding.first_appeared``):
the first night whose own evidence shows it, else the first night of the evidence that decides it. One night
decides exactly as ``decide`` does.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np

from mapcheck.changes.batch import PoseIndex, line_in_view
from mapcheck.changes.decide import decide
from mapcheck.changes.evidence import DetectionRates, EvidenceAccumulator
from mapcheck.changes.findings import DecisionParams, Finding, night_of_ns
from mapcheck.changes.new_lines import place_new
from mapcheck.changes.posterior import posterior
from mapcheck.detect.bins import BIN_EDGES_M, bin_index

CHANGES = ("moved", "missing")
_MERGED = ("observations", "crossings", "vehicle_crossings")  # per-line lists
_LISTS = ("candidates", "poses")


def merged(accs: Sequence[EvidenceAccumulator]) -> EvidenceAccumulator:
    """One accumulator holding the evidence of ``accs`` (same map and grid), in their order."""
    first = accs[0]
    out = EvidenceAccumulator(first.hdmap, first.spec, first.max_range_m, first.search_margin_m,
                              first.angle_thresh_deg)
    for name in _MERGED:
        target = getattr(out, name)
        for sid in target:
            target[sid] = [x for a in accs for x in getattr(a, name)[sid]]
    for name in _LISTS:
        setattr(out, name, [x for a in accs for x in getattr(a, name)])
    out.stopped = {k: v for a in accs for k, v in a.stopped.items()}
    return out


def _run_start(statuses: Sequence[str]) -> int:
    """The first night of the newest run of per-night statuses that agree with the newest decisive one."""
    newest = None
    for n in range(len(statuses) - 1, -1, -1):
        s = statuses[n]
        if s == "unobserved":
            continue
        if newest is None:
            newest = s
        elif s != newest:
            return n + 1
    return 0


def decide_over_nights(
    nights: Sequence[tuple[str, EvidenceAccumulator]], rates: DetectionRates | None = None,
    params: DecisionParams | None = None,
) -> list[Finding]:
    """All findings over ``nights`` ((night, accumulator), oldest first); map lines by id, then new lines."""
    rates = rates or DetectionRates()
    p = params or DecisionParams()
    if len(nights) == 1:
        return [_appeared(f, nights[0][0]) for f in decide(nights[0][1], rates, p)]
    names = [n for n, _ in nights]
    singles = [{f.stop_line_id: f for f in decide(a, rates, p) if f.stop_line_id is not None} for _, a in nights]
    whole = merged([a for _, a in nights])
    decided: dict[int, list[Finding]] = {}

    def at(k: int) -> list[Finding]:  # the decisions over nights k.. (merged only for the starts used)
        if k not in decided:
            decided[k] = decide(whole if k == 0 else merged([a for _, a in nights[k:]]), rates, p)
        return decided[k]

    lines: list[Finding] = []
    for sid in sorted(whole.observations):
        statuses = [s[sid].finding for s in singles]
        start = _run_start(statuses)
        f = next(g for g in at(start) if g.stop_line_id == sid)
        if f.finding in CHANGES:
            shown = [n for n in range(start, len(names)) if statuses[n] == f.finding]
            f = _appeared(f, names[shown[0]] if shown else _first_night(f, names[start]))
        lines.append(f)
    starts = sorted({0, *(len(nights) - 2**j for j in range(len(nights).bit_length()) if 2**j < len(nights)),
                     *(k for k in decided)})
    new = _new_lines(nights, at, starts, lines, rates, p)
    return lines + place_new(whole, new)


def _first_night(f: Finding, default: str) -> str:
    return night_of_ns(f.first_seen_ns) if f.first_seen_ns is not None else default


def _appeared(f: Finding, night: str) -> Finding:
    return replace(f, first_appeared=night) if f.finding in (*CHANGES, "new") else f


def _new_lines(nights: Sequence[tuple[str, EvidenceAccumulator]], at: Callable[[int], list[Finding]],
               starts: Sequence[int], lines: Sequence[Finding], rates: DetectionRates, p: DecisionParams
               ) -> list[Finding]:
    """Each new line from the latest suffix start at or before its first detection, unless later nights saw it gone."""
    names = [n for n, _ in nights]
    taken = [f.centre_xy_m for f in lines if f.finding == "moved" and f.observed_xy_m is not None]
    out: list[Finding] = []
    for i, k in enumerate(starts):
        upto = names[starts[i + 1]] if i + 1 < len(starts) else "9999-99-99"
        for f in at(k):
            if f.finding != "new" or f.first_seen_ns is None or not night_of_ns(f.first_seen_ns) < upto:
                continue  # a line first detected later is taken from a later (tighter) suffix
            c = f.centre_xy_m
            if any(math.dist(c, t) <= p.cluster_radius_m for t in taken):
                continue  # the new place of a moved line, or found again from a longer suffix
            assert f.last_seen_ns is not None
            if _gone_since(f, night_of_ns(f.last_seen_ns), nights, rates, p):
                continue
            taken.append(c)
            out.append(_appeared(replace(f, intersection_id=""), night_of_ns(f.first_seen_ns)))
    return out


def _gone_since(f: Finding, last: str, nights: Sequence[tuple[str, EvidenceAccumulator]], rates: DetectionRates,
                p: DecisionParams) -> bool:
    """The nights after ``last`` had the line's place in view often enough, never detecting it, to call it gone."""
    assert f.observed_xy_m is not None
    geom = np.asarray(f.observed_xy_m)[[0, -1]]
    bins: list[int] = []
    for night, acc in nights:
        if night <= last or not acc.poses:
            continue
        _, rng = line_in_view(geom, PoseIndex([pose for _, _, pose in acc.poses]), acc.spec, acc.max_range_m)
        bins += [int(b) for b in bin_index(rng, BIN_EDGES_M)]
    if len(bins) < p.min_observations:
        return False
    return posterior(bins, [False] * len(bins), rates, worn=False) < 1.0 - p.decide_p
