"""report.html: one self-contained file (inline SVG, CSS, a little JS, PNGs as data URIs) that works offline.

Every value that comes from a map or a log is escaped with ``html.escape``. The intersection drawings are
report/drawing.py's, the review controls report/review_html.py's.
"""

from __future__ import annotations

import base64
import html
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mapcheck.changes.findings import Finding
from mapcheck.geo import MapFrame
from mapcheck.report import review_html
from mapcheck.report.channels import channels_line
from mapcheck.report.drawing import COLORS, DrawingContext, Drawn, intersection_svg
from mapcheck.report.history import CHANGES, finding_keys
from mapcheck.report.review import Reviews

_CSS = """
body{font-family:system-ui,sans-serif;margin:1.5em;color:#222}
h1{font-size:1.4em} h2{font-size:1.15em;margin-top:1.6em}
table{border-collapse:collapse;font-size:.9em} th,td{border:1px solid #ccc;padding:.25em .5em;text-align:left}
th{background:#f3f3f3;cursor:pointer;user-select:none} th:after{content:" \\2195";color:#999}
.badge{display:inline-block;padding:0 .45em;border-radius:.3em;color:#fff;font-size:.85em}
.inter{display:inline-block;vertical-align:top;margin:.5em;border:1px solid #ddd;padding:.4em}
.snap img{max-width:640px;border:1px solid #ccc}
.legend span{margin-right:1em}
.rejected td{color:#777}
"""

_JS = """
document.querySelectorAll('table.sortable th').forEach(function(th){
  th.addEventListener('click', function(){
    var col = th.cellIndex;
    var table = th.closest('table'), body = table.tBodies[0];
    var rows = Array.prototype.slice.call(body.rows);
    var asc = th.getAttribute('data-dir') !== 'asc';
    rows.sort(function(a, b){
      var x = a.cells[col].getAttribute('data-v') || a.cells[col].textContent;
      var y = b.cells[col].getAttribute('data-v') || b.cells[col].textContent;
      var nx = parseFloat(x), ny = parseFloat(y);
      var c = (!isNaN(nx) && !isNaN(ny)) ? nx - ny : x.localeCompare(y);
      return asc ? c : -c;
    });
    rows.forEach(function(r){ body.appendChild(r); });
    th.setAttribute('data-dir', asc ? 'asc' : 'desc');
  });
});
"""


def _e(v: Any) -> str:
    return html.escape(str(v), quote=True)


def _pct(v: Any) -> str:
    return "" if v is None else f"{100 * float(v):.0f} %"


def _logs_html(summary: dict[str, Any]) -> str:
    """The "Logs" table (frames, duration, share of the drive on the map, skipped or not) and "Log issues"."""
    logs = summary.get("inputs", {}).get("logs", [])
    rows = []
    for e in logs:
        ov = e.get("overlap") or {}
        near = ov.get("nearest_m")
        skipped = e.get("skipped") or {}
        rows.append(
            "<tr>"
            f"<td>{_e(e.get('name', ''))}</td><td>{_e(e.get('frames', ''))}</td><td>{_e(e.get('duration_s', ''))}</td>"
            f"<td>{_e(_pct(ov.get('fraction')))}</td><td>{_e('' if near is None else f'{near:.0f}')}</td>"
            f"<td>{_e(_pct(ov.get('gnss_fraction')))}</td>"
            f"<td>{_e(skipped.get('reason', '') if skipped else 'used')}</td>"
            "</tr>"
        )
    names = ("log", "frames", "duration s", "on the map", "nearest m", "GNSS on the map", "skipped")
    head = "".join(f"<th>{h}</th>" for h in names)
    issues = [i for i in summary.get("issues", []) if i.get("primitive") == "log"]
    irows = [
        "<tr>"
        f"<td>{_e(i.get('log', ''))}</td><td>{_e(i.get('severity', ''))}</td><td>{_e(i.get('kind', ''))}</td>"
        f"<td>{_e(i.get('topic') or '')}</td><td>{_e('' if i.get('time') is None else i['time'])}</td>"
        f"<td>{_e(i.get('message', ''))}</td>"
        "</tr>"
        for i in issues
    ]
    ihead = "".join(f"<th>{h}</th>" for h in ("log", "severity", "kind", "topic", "time s", "message"))
    return (
        f'<h2>Logs</h2><table class="sortable" id="logs"><thead><tr>{head}</tr></thead>'
        f"<tbody>{''.join(rows)}</tbody></table>"
        f"{_channels_html(logs)}"
        '<h2>Log issues</h2>'
        + (f'<table class="sortable" id="log-issues"><thead><tr>{ihead}</tr></thead><tbody>{"".join(irows)}</tbody>'
           "</table>" if irows else "<p>none</p>")
    )


def _channels_html(logs: list[dict[str, Any]]) -> str:
    """One "Channels" line per log: the frames with lidar, camera layers and traffic, and the missing groups."""
    if not logs:
        return ""
    items = "".join(
        f'<li class="channels">Channels of <b>{_e(e.get("name", ""))}</b>: {_e(channels_line(e.get("channels")))}</li>'
        for e in logs
    )
    return f'<h2>Channels</h2><ul id="channels">{items}</ul>'


_COLUMNS = ("finding", "id", "stop line", "intersection", "offset m", "angle deg", "observations", "detections",
            "confidence", "logs", "snapshot", "edit", "review")


@dataclass(frozen=True)
class PageReview:
    """What the page knows of reviews: each finding's id (history key), the decisions and the report's id."""

    ids: Sequence[str] = ()
    reviews: Reviews = field(default_factory=Reviews)
    report: str = ""


def _row(k: int, f: Finding, fid: str, reviews: Reviews, snapshots: dict[str, bytes], frame: MapFrame | None) -> str:
    """One findings-table row; changes get the review controls (with an earlier decision's badge and note)."""
    key = str(f.stop_line_id) if f.stop_line_id is not None else f"new-{k}"
    review, status = "", reviews.status(fid, f.finding)
    if f.finding in CHANGES:
        badge = f'<span class="badge reviewed" style="background:#555">{_e(status)}</span> ' if status else ""
        review = badge + review_html.review_cell(fid, f.finding, reviews.decisions[fid].note if status else "")
    return (
        f'<tr data-finding-id="{_e(fid)}">'
        f'<td><span class="badge" style="background:{COLORS[f.finding]}">{_e(f.finding)}</span></td>'
        f"<td><code>{_e(fid)}</code></td>"
        f"<td>{_e(f.stop_line_id if f.stop_line_id is not None else '')}</td>"
        f"<td>{_e(f.intersection_id)}</td>"
        f'<td data-v="{f.offset_m:.3f}">{f.offset_m:.2f}</td>'
        f'<td data-v="{f.angle_deg:.2f}">{f.angle_deg:+.1f}</td>'
        f"<td>{f.observations}</td><td>{f.detections}</td>"
        f'<td data-v="{f.confidence:.4f}">{f.confidence:.2f}</td>'
        f"<td>{_e(', '.join(f.logs))}</td>"
        f"<td>{'<a href=#snap-' + _e(key) + '>frame</a>' if key in snapshots else ''}</td>"
        f"<td>{_josm_link(f, frame)}</td>"
        f"<td>{review}</td>"
        "</tr>"
    )


def _drawings(findings: Sequence[Finding], ids: Sequence[str], statuses: Sequence[str | None],
              context: DrawingContext | None) -> str:
    """One drawing per intersection with findings, sorted by intersection id."""
    by_int: dict[str, list[Drawn]] = {}
    for f, fid, st in zip(findings, ids, statuses, strict=True):
        by_int.setdefault(f.intersection_id, []).append(Drawn(f, fid, st))
    out = []
    for iid in sorted(by_int):
        ds = by_int[iid]
        changed = sum(d.finding.finding in CHANGES for d in ds)
        out.append(f'<div class="inter" id="int-{_e(iid)}"><b>{_e(iid)}</b> &middot; {len(ds)} lines, {changed} '
                   f"changed<br>{intersection_svg(iid, ds, context)}</div>")
    return "".join(out)


def _initial_decisions(findings: Sequence[Finding], ids: Sequence[str], reviews: Reviews) -> dict[str, Any]:
    """The decisions that apply to this report's changes, as review.json holds them (the page starts with them)."""
    out: dict[str, Any] = {}
    for f, fid in zip(findings, ids, strict=True):
        if reviews.status(fid, f.finding) is not None:
            out[fid] = {**reviews.decisions[fid].as_json(), "finding": f.finding}
    return out


def render_html(
    summary: dict[str, Any],
    findings: Sequence[Finding],
    snapshots: dict[str, bytes],
    title: str = "mapcheck report",
    frame: MapFrame | None = None,
    review: PageReview | None = None,
    context: DrawingContext | None = None,
) -> str:
    """The whole page. ``snapshots`` maps a finding key (``"<stop_line_id>"`` or ``"new-<k>"``) to PNG bytes.

    With the map's ``frame``, every finding links to JOSM's remote control (``load_and_zoom`` on its place).
    ``review`` gives the finding ids and earlier decisions (rejected changes are listed apart); ``context`` what
    the intersection drawings show beside the findings.
    """
    counts = summary["counts"]
    rv = review or PageReview()
    ids = list(rv.ids) if len(rv.ids) == len(findings) else finding_keys(findings, None)
    statuses = [rv.reviews.status(fid, f.finding) for f, fid in zip(findings, ids, strict=True)]
    rows: list[str] = []
    rejected: list[str] = []
    for k, (f, fid, st) in enumerate(zip(findings, ids, statuses, strict=True)):
        (rejected if st == "rejected" else rows).append(_row(k, f, fid, rv.reviews, snapshots, frame))
    snaps = []
    for key in sorted(snapshots):
        b64 = base64.b64encode(snapshots[key]).decode("ascii")
        snaps.append(
            f'<div class="snap" id="snap-{_e(key)}"><h3>{_e(key)}</h3>'
            f'<img alt="grid and prediction for {_e(key)}" src="data:image/png;base64,{b64}"></div>'
        )
    legend = "".join(f'<span><span class="badge" style="background:{c}">{k}</span></span>' for k, c in COLORS.items())
    inputs = summary.get("inputs", {})
    logs = inputs.get("logs", [])
    n_skipped = len(summary.get("skipped_logs", []))
    head = "".join(f"<th>{h}</th>" for h in _COLUMNS)
    meta = json.dumps({"counts": counts}, sort_keys=True)
    rejected_html = (
        f'<table class="sortable rejected" id="rejected"><thead><tr>{head}</tr></thead>'
        f"<tbody>{''.join(rejected)}</tbody></table>" if rejected else "<p>none</p>"
    )
    return (
        "<!DOCTYPE html><html lang=en><head><meta charset=utf-8>"
        f"<title>{_e(title)}</title><style>{_CSS}{review_html.CSS}</style></head><body>"
        f"<h1>{_e(title)}</h1>"
        f"<p>Map: <code>{_e(inputs.get('map', {}).get('path', ''))}</code> &middot; logs: {len(logs)}"
        f"{f' ({n_skipped} skipped)' if n_skipped else ''} &middot; "
        f"model: <code>{_e(summary.get('model', {}).get('name', ''))}</code></p>"
        f'<p id="counts" data-counts="{_e(meta)}">'
        + " ".join(f'<span class="badge" style="background:{COLORS[k]}">{_e(k)} {v}</span>' for k, v in counts.items())
        + "</p>"
        f"{_since_html(summary)}"
        f'<h2>Findings</h2><table class="sortable" id="findings"><thead><tr>{head}</tr></thead>'
        f"<tbody>{''.join(rows)}</tbody></table>"
        f'<h2 id="rejected-by-review">Rejected by review</h2>{rejected_html}'
        f"{review_html.review_panel(rv.report, _initial_decisions(findings, ids, rv.reviews))}"
        f'<h2>Intersections</h2><p class="legend">{legend} dashed = map, solid = observed; each drawing is in the map '
        f"frame, north up</p>{_drawings(findings, ids, statuses, context)}"
        f"{_logs_html(summary)}"
        f"<h2>Snapshots</h2>{''.join(snaps) or '<p>none</p>'}"
        f"<script>{_JS}{review_html.JS}</script></body></html>\n"
    )


def _since_html(summary: dict[str, Any]) -> str:
    """The "since last night" section: new, regressed and resolved changes first, then how many persist."""
    hist = summary.get("history") or {}
    since = hist.get("since_last_night") or {}
    if not hist:
        return ""
    prev = hist.get("previous_report")
    parts = []
    for status in ("new", "regressed", "resolved"):
        keys = since.get(status) or []
        items = "".join(f"<li>{_e(k)}</li>" for k in keys)
        parts.append(f'<div id="since-{status}"><b>{status}</b> {len(keys)}<ul>{items}</ul></div>')
    return (
        f'<h2>Since last night</h2><p id="since">night {_e(hist.get("night", ""))}; compared with '
        f"{_e(prev) if prev else 'no earlier report'}; persisting {_e(since.get('persisting', 0))}</p>"
        + "".join(parts)
    )


JOSM_REMOTE = "http://127.0.0.1:8111/load_and_zoom"  # JOSM's remote control (Preferences > Remote Control)
JOSM_MARGIN_M = 15.0


def _josm_link(f: Finding, frame: MapFrame | None) -> str:
    """An "open in JOSM" link that zooms JOSM to the finding (its map and observed lines, 15 m around)."""
    parts = [xy for xy in (f.map_xy_m, f.observed_xy_m) if xy is not None]
    if frame is None or not frame.georeferenced or not parts:
        return ""
    xy = np.concatenate(parts)
    lo, hi = xy.min(axis=0) - JOSM_MARGIN_M, xy.max(axis=0) + JOSM_MARGIN_M
    ll = frame.to_wgs84(np.array([lo, hi]))
    q = (f"left={ll[:, 0].min():.7f}&right={ll[:, 0].max():.7f}&top={ll[:, 1].max():.7f}"
         f"&bottom={ll[:, 1].min():.7f}")
    return f'<a class="josm" href="{_e(JOSM_REMOTE + "?" + q)}" target="josm">open in JOSM</a>'
