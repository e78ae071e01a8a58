"""Every finding in report.html links to JOSM's remote control, zoomed on its place."""

from __future__ import annotations

import html
import re
from urllib.parse import parse_qs, urlparse

import numpy as np

from mapcheck.changes.findings import Finding
from mapcheck.geo import MapFrame
from mapcheck.report.html import render_html
from mapcheck.report.summary import summary_document


def test_findings_link_to_josm_load_and_zoom_around_their_lines() -> None:
    frame = MapFrame.transverse_mercator(49.0, 8.4)
    xy = np.array([[100.0, 50.0], [100.0, 53.5]])
    f = Finding(finding="moved", stop_line_id=7, intersection_id="int-7", confidence=0.99, observations=9,
                detections=9, map_xy_m=xy, observed_xy_m=xy + [1.2, 0.0])
    summary = summary_document([f], {"map": {"path": "m.osm"}, "logs": []}, {"name": "x"}, "c")
    page = render_html(summary, [f], {}, frame=frame)
    hrefs = re.findall(r'class="josm" href="([^"]+)"', page)
    assert len(hrefs) == 1
    url = urlparse(html.unescape(hrefs[0]))
    assert (url.scheme, url.netloc, url.path) == ("http", "127.0.0.1:8111", "/load_and_zoom")
    q = {k: float(v[0]) for k, v in parse_qs(url.query).items()}
    lon, lat = frame.to_wgs84(np.vstack([xy, xy + [1.2, 0.0]])).T
    assert q["left"] < lon.min() < lon.max() < q["right"] and q["bottom"] < lat.min() < lat.max() < q["top"]
    assert q["right"] - q["left"] < 0.001  # zoomed on the line (tens of metres), not the whole map
    assert "josm" not in render_html(summary, [f], {})  # no frame, no link
