"""``--window``: the evidence of earlier nights from the store, beside tonight's logs, and the nights to decide on.

The earlier logs are those of the earlier reports in the same reports folder (``reports/<night>/summary.json``,
the nightly job of one map: a store shared by many maps holds other places' logs too). One joins tonight's
decision when the store holds its evidence under tonight's model and per-log settings (the key tonight's run
would give it), it starts within the window before the newest log time of tonight's logs, it is not one of
tonight's logs, and its ego track overlaps the map. The logs are then grouped by night (the UTC date of a log's
latest time), oldest first, for ``changes.window.decide_over_nights``.
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from mapcheck.errors import InputError
from mapcheck.hdmap import HDMap
from mapcheck.report.history import earlier_reports, night_of
from mapcheck.validate.evidence import StoreSink
from mapcheck.validate.overlap import Bounds, map_bounds, track_overlap
from mapcheck.validate.process import LogResult
from mapcheck.validate.store import store_key

_UNITS_S = {"d": 86400.0, "h": 3600.0}
_SPEC = re.compile(r"^\s*(\d+(?:\.\d+)?)\s*([dh])\s*$")
DEFAULT_WINDOW = "14d"


def parse_window(spec: str) -> float:
    """Seconds of a window ``14d`` / ``36h`` / ``0`` (tonight's logs only); InputError naming the flag otherwise."""
    if spec.strip() == "0":
        return 0.0
    m = _SPEC.match(spec)
    if m is None:
        raise InputError(f"--window {spec!r} is not a duration", hint="pass days or hours, e.g. --window 14d, 36h or 0")
    return float(m.group(1)) * _UNITS_S[m.group(2)]


@dataclass
class WindowEvidence:
    """What the window added: the earlier logs' results and the entries left out, by reason."""

    window_s: float
    earlier: list[LogResult] = field(default_factory=list)
    left_out: dict[str, int] = field(default_factory=dict)

    def summary(self, nights: Sequence[str]) -> dict[str, object]:
        """summary.json's ``window``."""
        return {
            "days": round(self.window_s / 86400.0, 3),
            "nights": list(nights),
            "earlier_logs": sorted(r.log for r in self.earlier),
            "left_out": dict(sorted(self.left_out.items())),
        }


def _earlier_logs(out_dir: Path) -> list[str]:
    """The log digests of the reports before ``out_dir`` in its folder (by name), oldest report first."""
    shas: list[str] = []
    for d in earlier_reports(out_dir):
        try:
            doc = json.loads((d / "summary.json").read_text(encoding="utf-8"))
            logs = doc["inputs"]["logs"]
        except (OSError, ValueError, KeyError, TypeError):
            continue
        for lg in logs if isinstance(logs, list) else []:
            sha = lg.get("sha256") if isinstance(lg, dict) else None
            if isinstance(sha, str) and sha not in shas:
                shas.append(sha)
    return shas


def earlier_evidence(sink: StoreSink, out_dir: Path, hd: HDMap, tonight: Sequence[LogResult],
                     tonight_keys: set[str], model_sha: str, evidence_digest: str, window_s: float) -> WindowEvidence:
    """The earlier reports' logs within ``window_s`` before the newest frame of ``tonight`` (see the module doc)."""
    got = WindowEvidence(window_s)
    stamps = [f.stamp_ns for r in tonight for f in r.frames]
    if window_s <= 0 or not stamps:
        return got
    end_ns, start_ns = max(stamps), max(stamps) - int(window_s * 1e9)
    bounds = map_bounds(hd)

    def skip(reason: str) -> None:
        got.left_out[reason] = got.left_out.get(reason, 0) + 1

    for sha in _earlier_logs(out_dir):
        key = store_key(sha, model_sha, evidence_digest)
        if key in tonight_keys:
            continue
        res = sink.load(key)
        if res is None:
            skip("not in the store under this model and settings")
        elif not res.frames:
            skip("no frame")
        elif not start_ns <= res.frames[0].stamp_ns <= end_ns:
            skip("outside the window")
        elif not _on_map(bounds, res):
            skip("off the map")
        else:
            got.earlier.append(res)
    got.earlier.sort(key=lambda r: (r.frames[0].stamp_ns, r.log, r.sha256))
    return got


def _on_map(bounds: Bounds | None, res: LogResult) -> bool:
    ov = None if bounds is None else track_overlap(bounds, res.ego_trace[:, 1:3])
    return ov is not None and ov.fraction > 0


def by_night(results: Sequence[LogResult]) -> dict[str, list[LogResult]]:
    """The results grouped by night (UTC date of each log's latest frame), nights oldest first."""
    out: dict[str, list[LogResult]] = {}
    for r in results:
        out.setdefault(night_of(f.stamp_ns for f in r.frames), []).append(r)
    return dict(sorted(out.items()))
