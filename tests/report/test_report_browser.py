"""report.html in headless Chromium: it renders, the drawings are drawn in the finding colours, the review works.

A real report (the report writer on the crossing fixture, with a crosswalk, ego tracks, detections and one earlier
rejection) is opened three ways: a screenshot, ``--dump-dom`` with decisions in the URL fragment, and
``--dump-dom`` of a copy with a probe script appended that measures the drawings and clicks the controls. The
browser runs in its own process group with a temporary profile and is killed with its group on timeout; no
process of it is left behind. Skips only when no Chromium is installed (.ci/run installs Debian's).
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import shutil
import signal
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mapcheck.report import write_report
from mapcheck.report.drawing import COLORS
from mapcheck.report.review import Decision, Reviews

from .review_fixtures import crossing_findings
from .test_report import _info

pytestmark = pytest.mark.slow

TIMEOUT_S = 120
WINDOW = (1280, 2000)


def chromium() -> str | None:
    """The Chromium binary, or None."""
    for name in ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable"):
        if shutil.which(name):
            return shutil.which(name)
    return None


def _group_alive(pgid: int) -> list[int]:
    """Processes still in the process group ``pgid`` (Linux /proc)."""
    alive = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[2]) == pgid and fields[0] != "Z":
            alive.append(int(stat.parent.name))
    return alive


def run_browser(exe: str, tmp: Path, url: str, *args: str) -> tuple[int, str, str]:
    """Run headless Chromium on ``url`` in a new process group; (returncode, stdout, stderr). Kills the group after."""
    profile = tmp / f"profile-{time.monotonic_ns()}"
    cmd = [exe, "--headless", "--disable-gpu", "--no-sandbox", "--no-first-run", "--disable-background-networking",
           "--disable-component-update", "--disable-sync", "--disable-quic", "--disable-extensions",
           f"--user-data-dir={profile}", f"--window-size={WINDOW[0]},{WINDOW[1]}", "--hide-scrollbars",
           "--enable-logging=stderr", "--v=0", *args, url]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=TIMEOUT_S)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        pytest.fail(f"chromium did not finish within {TIMEOUT_S} s: {' '.join(cmd)}")
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # helpers (crashpad, zygote) that outlived the browser
        except ProcessLookupError:
            pass
    for _ in range(50):
        if not _group_alive(proc.pid):
            break
        time.sleep(0.1)
    assert _group_alive(proc.pid) == [], "chromium left processes behind"
    shutil.rmtree(profile, ignore_errors=True)
    return proc.returncode, out, err


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """A report of the crossing (moved, missing, new; a crosswalk; two drives) where a review rejected the new line."""
    d = tmp_path_factory.mktemp("browser")
    c = crossing_findings(d)
    new_id = c.finding_id("new")
    reviews = Reviews({new_id: Decision("reject", "a <b>shadow</b>", "bo", "new")})
    out = d / "2026-12-01"
    write_report(out, c.findings, c.hdmap.frame, dataclasses.replace(_info(), gpkg=c.extras(), hdmap=c.hdmap,
                                                                     reviews=reviews))
    return {"dir": d, "html": out / "report.html", "findings": c.findings, "new_id": new_id,
            "moved_id": c.finding_id("moved"), "missing_id": c.finding_id("missing")}


@pytest.fixture(scope="module")
def exe() -> str:
    found = chromium()
    if found is None:
        pytest.skip("no chromium binary on PATH (.ci/run installs Debian's chromium package)")
    return found


def _console_errors(stderr: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if "CONSOLE" in ln and re.search(r"error|Uncaught", ln, re.I)]


def _review_json(dom: str) -> dict[str, Any]:
    m = re.search(r'<pre id="review-json">(.*?)</pre>', dom, re.S)
    assert m, "no review JSON in the DOM"
    import html

    return dict(json.loads(html.unescape(m.group(1))))


VIRTUAL_TIME = ("--run-all-compositor-stages-before-draw", "--virtual-time-budget=2000")


def test_the_dom_has_the_drawings_the_controls_and_the_fragment_decisions(exe: str, report: dict[str, Any],
                                                                          tmp_path: Path) -> None:
    url = report["html"].as_uri() + f"#review=accept:{report['moved_id']};reject:{report['missing_id']}&reviewer=ana"
    rc, dom, err = run_browser(exe, tmp_path, url, *VIRTUAL_TIME, "--dump-dom")
    assert rc == 0, err[-2000:]
    assert _console_errors(err) == []
    intersections = sorted({f.intersection_id for f in report["findings"]})
    assert sorted(re.findall(r'<svg [^>]*class="inter-svg" data-intersection="([^"]+)"', dom)) == intersections
    for layer in ("lanes", "crosswalks", "tracks", "detections", "scale-bar", "north-arrow", "legend"):
        assert f'class="{layer}"' in dom
    changes = [f for f in report["findings"] if f.finding in ("moved", "missing", "new")]
    assert dom.count('data-decision="accept"') == len(changes) == dom.count('data-decision="reject"')
    doc = _review_json(dom)
    assert doc["format"] == "mapcheck.review/1" and doc["report"] == "2026-12-01"
    assert doc["decisions"][report["moved_id"]] == {"decision": "accept", "note": "", "reviewer": "ana",
                                                    "finding": "moved"}
    assert doc["decisions"][report["missing_id"]]["decision"] == "reject"
    assert doc["decisions"][report["new_id"]]["note"] == "a <b>shadow</b>"  # the earlier rejection, kept
    assert f'data-id="{report["moved_id"]}" data-finding="moved" data-state="accept"' in dom
    link = re.search(r'<a id="review-download" download="review.json" href="([^"]+)"', dom)
    assert link and link.group(1).startswith("data:application/json")
    rejected = dom[dom.index('id="rejected"'): dom.index('id="review"')]
    assert report["new_id"] in rejected and "<b>shadow</b>" not in dom.replace("&lt;b&gt;", "")


PROBE = """<script>
(function(){
  var rects = Array.prototype.map.call(document.querySelectorAll('svg.inter-svg'), function(s){
    var r = s.getBoundingClientRect();
    return {id: s.getAttribute('data-intersection'), x: r.left + scrollX, y: r.top + scrollY, w: r.width, h: r.height};
  });
  function click(id, verb){
    document.querySelector('.review[data-id="' + id + '"] button[data-decision="' + verb + '"]').click();
  }
  CLICKS
  var pre = document.createElement('pre');
  pre.id = 'probe';
  pre.textContent = JSON.stringify(rects);
  document.body.appendChild(pre);
})();
</script></body>"""


def _probe(exe: str, report: dict[str, Any], tmp_path: Path, fragment: str, clicks: str) -> tuple[list[Any], str]:
    page = report["html"].read_text(encoding="utf-8")
    probe = report["html"].with_name("probe.html")
    probe.write_text(page.replace("</body>", PROBE.replace("CLICKS", clicks), 1), encoding="utf-8")
    rc, dom, err = run_browser(exe, tmp_path, probe.as_uri() + fragment, *VIRTUAL_TIME, "--dump-dom")
    assert rc == 0, err[-2000:]
    m = re.search(r'<pre id="probe">(.*?)</pre>', dom, re.S)
    assert m, err[-2000:]
    return json.loads(m.group(1)), dom


def test_clicking_accept_and_reject_updates_the_review_json(exe: str, report: dict[str, Any], tmp_path: Path) -> None:
    clicks = (f"click('{report['missing_id']}', 'accept'); click('{report['moved_id']}', 'reject');"
              f"click('{report['moved_id']}', 'accept'); click('{report['new_id']}', 'reject');")
    _, dom = _probe(exe, report, tmp_path, "#reviewer=cy", clicks)
    decisions = _review_json(dom)["decisions"]
    assert decisions[report["missing_id"]] == {"decision": "accept", "note": "", "reviewer": "cy",
                                               "finding": "missing"}
    assert decisions[report["moved_id"]]["decision"] == "accept"  # reject, then accept: the last click wins
    assert report["new_id"] not in decisions  # it was rejected; clicking Reject again clears the decision


def _near(img: np.ndarray, hex_colour: str, tol: int = 40) -> int:
    rgb = np.array([int(hex_colour[k: k + 2], 16) for k in (1, 3, 5)])
    bgr = rgb[::-1]
    return int((np.abs(img.astype(int) - bgr).max(axis=2) <= tol).sum())


def _faded(hex_colour: str, opacity: float = 0.45, background: str = "#f7f7f4") -> str:
    """The colour drawn at ``opacity`` over the drawing's background."""
    a = np.array([int(hex_colour[k: k + 2], 16) for k in (1, 3, 5)])
    b = np.array([int(background[k: k + 2], 16) for k in (1, 3, 5)])
    return "#" + "".join(f"{round(v):02x}" for v in opacity * a + (1 - opacity) * b)


def test_the_screenshot_shows_the_drawings_in_the_finding_colours(exe: str, report: dict[str, Any],
                                                                  tmp_path: Path) -> None:
    import cv2

    fragment = f"#review=accept:{report['moved_id']}"
    shot = tmp_path / "report.png"
    rc, _, err = run_browser(exe, tmp_path, report["html"].as_uri() + fragment, *VIRTUAL_TIME,
                             f"--screenshot={shot}")
    assert rc == 0, err[-2000:]
    img = cv2.imread(str(shot), cv2.IMREAD_COLOR)
    assert img is not None and img.shape[:2] == (WINDOW[1], WINDOW[0])
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 200  # text, badges, drawings: not a blank page
    rects, _ = _probe(exe, report, tmp_path, fragment, "")
    iid = next(f.intersection_id for f in report["findings"] if f.finding == "moved")
    main = next(r for r in rects if r["id"] == iid)
    x0, y0 = int(main["x"]), int(main["y"])
    assert y0 + main["h"] <= WINDOW[1], "the first drawing is below the screenshot"
    crop = img[y0: y0 + int(main["w"]), x0: x0 + int(main["w"])]  # the map window (the legend is below it)
    for finding in ("moved", "missing", "confirmed"):
        assert _near(crop, COLORS[finding]) > 30, f"no {finding} pixels in the drawing"
    assert _near(crop, _faded(COLORS["new"]), tol=25) > 30, "the rejected new line is not drawn faded"
    assert _near(crop, COLORS["new"], tol=25) == 0
    assert len(np.unique(crop.reshape(-1, 3), axis=0)) > 30
