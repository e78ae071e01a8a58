"""The intersection drawings of report.html: one inline SVG per intersection, map frame, north up.

Around an intersection's findings each drawing shows the lanelets' bounds, the crosswalk lanelets, the ego tracks
of the logs that passed, the registered detections (map frame; coloured by the finding line they lie on, grey
otherwise), the map and observed lines coloured by finding, their labels, a scale bar, a north arrow and a legend.
Every label is escaped; coordinates are rounded, so the same inputs give the same text.
"""

from __future__ import annotations

import hashlib
import html
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from mapcheck.changes.findings import Finding
from mapcheck.hdmap import HDMap
from mapcheck.typing import FloatArray

COLORS = {"confirmed": "#2e7d32", "moved": "#ef6c00", "missing": "#c62828", "new": "#1565c0", "unobserved": "#9e9e9e"}
LANE, CROSSWALK, CROSSWALK_EDGE, TRACK, DETECTION = "#b0b0b0", "#fff3c4", "#c9a400", "#8e24aa", "#616161"
MARGIN_M = 12.0  # context drawn around the findings' lines
MIN_SPAN_M = 24.0
MAX_DETECTIONS = 400  # per drawing; more are thinned evenly (deterministic)
NEAR_LINE_M = 2.5  # a detection this close to a finding's line is drawn in that finding's colour
LEGEND_PX = 58


@dataclass(frozen=True)
class DrawingContext:
    """What the drawings show beside the findings, map frame: lane bounds, crosswalks, tracks and detections."""

    lane_bounds: tuple[FloatArray, ...] = ()  # (K, 2) polylines
    crosswalks: tuple[FloatArray, ...] = ()  # (K, 2) closed outlines
    tracks: tuple[tuple[str, FloatArray], ...] = ()  # (log, (N, 2))
    detections: FloatArray = field(default_factory=lambda: np.zeros((0, 2, 2)))  # (M, 2, 2) segments

    @classmethod
    def build(cls, hdmap: HDMap | None, tracks: dict[str, FloatArray] | None = None,
              detections: Sequence[FloatArray] = ()) -> DrawingContext:
        """From the map's lanelets (road bounds once per way; crosswalk lanelets as outlines) and the runs' data."""
        bounds: dict[int, FloatArray] = {}
        walks: list[FloatArray] = []
        lanelets = hdmap.lanelets if hdmap is not None else {}
        for lid in sorted(lanelets):
            lt = lanelets[lid]
            if lt.tags.get("subtype") == "crosswalk":
                walks.append(np.concatenate([lt.left_m, lt.right_m[::-1], lt.left_m[:1]]))
            elif lt.is_road:
                bounds.setdefault(lt.left_id, lt.left_m)
                bounds.setdefault(lt.right_id, lt.right_m)
        dets = np.asarray(list(detections), dtype=np.float64).reshape(-1, 2, 2)
        trk = tuple((log, np.asarray(xy, dtype=np.float64)) for log, xy in sorted((tracks or {}).items())
                    if len(xy) >= 2)
        return cls(tuple(bounds[k] for k in sorted(bounds)), tuple(walks), trk, dets)

    @cached_property
    def boxes(self) -> dict[str, FloatArray]:
        """(N, 4) min x, min y, max x, max y of the lane bounds, crosswalks and tracks (computed once)."""
        def box(polys: Sequence[FloatArray]) -> FloatArray:
            return np.array([[*p.min(axis=0), *p.max(axis=0)] for p in polys]).reshape(-1, 4)
        return {"lanes": box(self.lane_bounds), "crosswalks": box(self.crosswalks),
                "tracks": box([xy for _, xy in self.tracks])}

    @cached_property
    def detection_mids(self) -> FloatArray:
        """(M, 2) the detections' midpoints."""
        return self.detections.mean(axis=1) if len(self.detections) else np.zeros((0, 2))


@dataclass(frozen=True)
class Drawn:
    """One finding as drawn: its id and review status (None: no decision)."""

    finding: Finding
    finding_id: str
    review: str | None = None


def _e(v: object) -> str:
    return html.escape(str(v), quote=True)


class _View:
    """The square window (map frame) and its pixel transform: x right, north (map y) up."""

    def __init__(self, polys: Sequence[FloatArray], size_px: int) -> None:
        allp = np.concatenate(polys)
        lo, hi = allp.min(axis=0) - MARGIN_M, allp.max(axis=0) + MARGIN_M
        span = float(max(hi[0] - lo[0], hi[1] - lo[1], MIN_SPAN_M))
        centre = 0.5 * (lo + hi)
        self.lo, self.hi = centre - span / 2, centre + span / 2
        self.size, self.scale, self.span = size_px, size_px / span, span

    def pts(self, xy: FloatArray) -> str:
        s, lo, n = self.scale, self.lo, self.size
        return " ".join(f"{(x - lo[0]) * s:.1f},{n - (y - lo[1]) * s:.1f}" for x, y in xy)

    def xy(self, p: FloatArray) -> tuple[float, float]:
        return (float(p[0] - self.lo[0]) * self.scale, self.size - float(p[1] - self.lo[1]) * self.scale)

    def hits(self, boxes: FloatArray) -> list[int]:
        """The indices of the (N, 4) boxes that meet the window."""
        lo, hi = self.lo, self.hi
        meet = (boxes[:, 2] >= lo[0]) & (boxes[:, 3] >= lo[1]) & (boxes[:, 0] <= hi[0]) & (boxes[:, 1] <= hi[1])
        return [int(i) for i in np.flatnonzero(meet)]

    def clip(self, xy: FloatArray, simplify_m: float = 0.0) -> Iterator[FloatArray]:
        """The parts of a polyline inside the window (shapely's clip_by_rect), optionally simplified."""
        import shapely
        from shapely.geometry import LineString

        geom = shapely.clip_by_rect(LineString(xy), self.lo[0], self.lo[1], self.hi[0], self.hi[1])
        if simplify_m > 0:
            geom = geom.simplify(simplify_m)
        for part in getattr(geom, "geoms", [geom]):
            if not part.is_empty and part.geom_type == "LineString" and len(part.coords) >= 2:
                yield np.asarray(part.coords, dtype=np.float64)


def _finding_line(f: Finding) -> FloatArray | None:
    return f.observed_xy_m if f.finding in ("moved", "new") and f.observed_xy_m is not None else f.map_xy_m


def _seg_distance(p: FloatArray, line: FloatArray) -> FloatArray:
    """Distance of points ``p`` (M, 2) to a polyline (K, 2)."""
    best = np.full(len(p), np.inf)
    for a, b in zip(line[:-1], line[1:], strict=True):
        d = b - a
        t = np.clip(((p - a) @ d) / max(float(d @ d), 1e-12), 0.0, 1.0)
        best = np.minimum(best, np.hypot(*(p - (a + t[:, None] * d)).T))
    return best


def _darker(hex_colour: str, f: float = 0.55) -> str:
    """The colour mixed with black (a finding's detections stand out around its line)."""
    rgb = [int(hex_colour[k: k + 2], 16) for k in (1, 3, 5)]
    return "#" + "".join(f"{round(c * f):02x}" for c in rgb)


def _detections_svg(view: _View, ctx: DrawingContext, drawn: Sequence[Drawn]) -> list[str]:
    """The detections inside the window, each coloured by the finding line it lies on (grey otherwise)."""
    d = ctx.detections
    if not len(d):
        return []
    mid = ctx.detection_mids
    inside = np.flatnonzero(((mid >= view.lo) & (mid <= view.hi)).all(axis=1))
    if len(inside) > MAX_DETECTIONS:
        inside = inside[np.linspace(0, len(inside) - 1, MAX_DETECTIONS).round().astype(int)]
    colour = np.full(len(inside), DETECTION, dtype=object)
    dist = np.full(len(inside), NEAR_LINE_M)
    for dr in drawn:
        line = _finding_line(dr.finding)
        if line is not None and len(inside):
            dd = _seg_distance(mid[inside], line)
            closer = dd < dist
            colour[closer], dist[closer] = _darker(COLORS[dr.finding.finding]), dd[closer]
    # the group's opacity, not each line's: a thousand overlapping detections do not pile up to black
    out = ['<g class="detections" stroke-width="1.2" opacity="0.6"><title>detections</title>']
    for k, i in enumerate(inside):
        out.append(f'<polyline points="{view.pts(d[i])}" stroke="{colour[k]}"/>')
    return [*out, "</g>"]


def _context_svg(view: _View, ctx: DrawingContext) -> list[str]:
    """Crosswalks, lane bounds and ego tracks inside the window."""
    out = [f'<g class="crosswalks" fill="{CROSSWALK}" stroke="{CROSSWALK_EDGE}" stroke-width="1">']
    for i in view.hits(ctx.boxes["crosswalks"]):
        out.append(f'<polygon points="{view.pts(ctx.crosswalks[i])}"><title>crosswalk</title></polygon>')
    out.append(f'</g><g class="lanes" fill="none" stroke="{LANE}" stroke-width="1.2">')
    out += [f'<polyline points="{view.pts(part)}"/>' for i in view.hits(ctx.boxes["lanes"])
            for part in view.clip(ctx.lane_bounds[i])]
    out.append(f'</g><g class="tracks" fill="none" stroke="{TRACK}" stroke-width="1.6" stroke-opacity="0.55">')
    for i in view.hits(ctx.boxes["tracks"]):
        log, xy = ctx.tracks[i]
        for part in view.clip(xy, simplify_m=0.2):
            out.append(f'<polyline points="{view.pts(part)}"><title>ego track {_e(log)}</title></polyline>')
    return [*out, "</g>"]


def _finding_svg(view: _View, dr: Drawn) -> list[str]:
    """A finding's map line (dashed when moved or missing), observed line and label."""
    f = dr.finding
    c, fid = COLORS[f.finding], _e(dr.finding_id)
    name = f"#{f.stop_line_id}" if f.stop_line_id is not None else "new"
    note = f" ({dr.review})" if dr.review else ""
    title = _e(f"{f.finding} {name}{note}")
    op = ' opacity="0.45"' if dr.review == "rejected" else ""
    out = [f'<g class="finding finding-{f.finding}" data-finding-id="{fid}"{op}>']
    if f.map_xy_m is not None:
        dash = ' stroke-dasharray="6,4"' if f.finding in ("moved", "missing") else ""
        width = 4 if f.finding in ("moved", "missing") else 3
        out.append(f'<polyline points="{view.pts(f.map_xy_m)}" fill="none" stroke="{c}" stroke-width="{width}"{dash}>'
                   f"<title>{title} (map)</title></polyline>")
    if f.observed_xy_m is not None and f.finding in ("moved", "new"):
        out.append(f'<polyline points="{view.pts(f.observed_xy_m)}" fill="none" stroke="{c}" stroke-width="5">'
                   f"<title>{title} (observed)</title></polyline>")
        if f.map_xy_m is not None:
            (x0, y0), (x1, y1) = view.xy(f.map_xy_m.mean(axis=0)), view.xy(f.observed_xy_m.mean(axis=0))
            out.append(f'<line x1="{x0:.1f}" y1="{y0:.1f}" x2="{x1:.1f}" y2="{y1:.1f}" stroke="{c}" '
                       'stroke-width="1.5" stroke-dasharray="2,2"/>')
    line = _finding_line(f)
    if line is not None and f.finding != "confirmed":
        x, y = view.xy(line.mean(axis=0))
        out.append(f'<text x="{x + 6:.1f}" y="{y - 6:.1f}" font-size="11" fill="{c}" stroke="#fff" '
                   f'stroke-width="3" paint-order="stroke">{_e(name + note)}</text>')
    return [*out, "</g>"]


def _scale_bar_m(span_m: float) -> float:
    """A round length near a fifth of the window."""
    return min((5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0), key=lambda v: abs(v - span_m / 5))


def _furniture_svg(view: _View) -> list[str]:
    """Scale bar (bottom left) and north arrow (top right)."""
    n, bar_m = view.size, _scale_bar_m(view.span)
    bar = bar_m * view.scale
    return [
        f'<g class="scale-bar"><line x1="10" y1="{n - 10}" x2="{10 + bar:.1f}" y2="{n - 10}" stroke="#222" '
        f'stroke-width="3"/><text x="10" y="{n - 15}" font-size="11">{bar_m:g} m</text></g>',
        f'<g class="north-arrow"><path d="M{n - 18},10 l6,16 l-6,-4 l-6,4 z" fill="#222"/>'
        f'<text x="{n - 22}" y="40" font-size="11">N</text></g>',
    ]


_LEGEND = (
    ("missing", f'<line x1="0" y1="0" x2="18" y2="0" stroke="{COLORS["missing"]}" stroke-width="4" '
                'stroke-dasharray="6,4"/>'),
    ("moved", f'<line x1="0" y1="0" x2="8" y2="0" stroke="{COLORS["moved"]}" stroke-width="4" '
     f'stroke-dasharray="3,2"/><line x1="10" y1="0" x2="18" y2="0" stroke="{COLORS["moved"]}" stroke-width="5"/>'),
    ("new", f'<line x1="0" y1="0" x2="18" y2="0" stroke="{COLORS["new"]}" stroke-width="5"/>'),
    ("confirmed", f'<line x1="0" y1="0" x2="18" y2="0" stroke="{COLORS["confirmed"]}" stroke-width="3"/>'),
    ("unobserved", f'<line x1="0" y1="0" x2="18" y2="0" stroke="{COLORS["unobserved"]}" stroke-width="3"/>'),
    ("lane bound", f'<line x1="0" y1="0" x2="18" y2="0" stroke="{LANE}" stroke-width="1.2"/>'),
    ("crosswalk", f'<rect x="0" y="-5" width="18" height="10" fill="{CROSSWALK}" stroke="{CROSSWALK_EDGE}"/>'),
    ("ego track", f'<line x1="0" y1="0" x2="18" y2="0" stroke="{TRACK}" stroke-width="1.6" stroke-opacity="0.55"/>'),
    ("detections", f'<line x1="0" y1="-2" x2="18" y2="-2" stroke="{DETECTION}" stroke-width="1"/>'
     f'<line x1="0" y1="2" x2="18" y2="2" stroke="{_darker(COLORS["moved"])}" stroke-width="1"/>'),
)


def _legend_svg(size_px: int) -> list[str]:
    """The legend band under the map window: three columns of swatches."""
    out = [f'<g class="legend" font-size="10" transform="translate(0,{size_px})">'
           f'<rect width="{size_px}" height="{LEGEND_PX}" fill="#fff"/>']
    col_w = size_px / 3
    for k, (label, swatch) in enumerate(_LEGEND):
        x, y = 6 + (k % 3) * col_w, 12 + (k // 3) * 17
        out.append(f'<g transform="translate({x:.1f},{y})">{swatch}<text x="23" y="4">{_e(label)}</text></g>')
    return [*out, "</g>"]


def intersection_svg(iid: str, drawn: Sequence[Drawn], ctx: DrawingContext | None = None, size_px: int = 440) -> str:
    """The SVG of one intersection ("" when none of its findings has a geometry)."""
    polys = [xy for d in drawn for xy in (d.finding.map_xy_m, d.finding.observed_xy_m) if xy is not None]
    if not polys:
        return ""
    view, ctx = _View(polys, size_px), ctx or DrawingContext()
    h = size_px + LEGEND_PX
    clip = "clip-" + hashlib.sha1(iid.encode("utf-8")).hexdigest()[:12]  # unique per page, deterministic
    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" class="inter-svg" data-intersection="{_e(iid)}" width="{size_px}" '
        f'height="{h}" viewBox="0 0 {size_px} {h}" role="img" aria-label="{_e(f"intersection {iid}")}">'
        f'<title>{_e(f"intersection {iid}")}</title>'
        f'<defs><clipPath id="{_e(clip)}"><rect width="{size_px}" height="{size_px}"/></clipPath></defs>'
        f'<rect width="{size_px}" height="{size_px}" fill="#f7f7f4" stroke="#ccc"/>'
        f'<g clip-path="url(#{_e(clip)})">',
        *_context_svg(view, ctx),
        *_detections_svg(view, ctx, drawn),
        *(p for d in sorted(drawn, key=lambda d: d.finding.finding == "confirmed", reverse=True)
          for p in _finding_svg(view, d)),
        "</g>",
        *_furniture_svg(view),
        *_legend_svg(size_px),
        "</svg>",
    ]
    return "".join(parts)
