"""report.html's review controls: Accept / Reject per finding and the review.json they build (plain inline JS).

A file:// page cannot write files, so the page shows the document in ``<pre id="review-json">`` and offers it as a
``data:`` download named review.json, for the reviewer to save into the night's report folder. Decisions made in
earlier reviews start selected. ``#review=accept:<id>;reject:<id>&reviewer=<name>`` in the URL sets decisions on
load (for links from a ticket, and for the browser test). Ids and notes go through ``textContent`` and data
attributes only, never ``innerHTML``.
"""

from __future__ import annotations

import html
import json
from typing import Any

from mapcheck.report.review import REVIEW_FORMAT

CSS = """
.review button{font-size:.8em;margin-right:.2em;border:1px solid #999;background:#fff;border-radius:.3em;cursor:pointer}
.review[data-state=accept] button.accept{background:#2e7d32;color:#fff;border-color:#2e7d32}
.review[data-state=reject] button.reject{background:#6d4c41;color:#fff;border-color:#6d4c41}
.review input.note{width:9em;font-size:.8em}
#review-json{background:#f6f6f6;border:1px solid #ddd;padding:.5em;height:14em;overflow:auto;font-size:.8em}
"""

JS = """
(function(){
  var data = JSON.parse(document.getElementById('review-data').textContent);
  var doc = {format: data.format, report: data.report, decisions: data.decisions || {}};
  var reviewer = document.getElementById('reviewer');
  var pre = document.getElementById('review-json'), link = document.getElementById('review-download');
  var controls = Array.prototype.slice.call(document.querySelectorAll('.review[data-id]'));
  var mine = {};  // ids decided on this page: the reviewer's name follows the name field
  function sorted(obj){
    var out = {};
    Object.keys(obj).sort().forEach(function(k){ out[k] = obj[k]; });
    return out;
  }
  function render(){
    controls.forEach(function(el){
      var d = doc.decisions[el.getAttribute('data-id')];
      el.setAttribute('data-state', d ? d.decision : '');
      el.querySelectorAll('button').forEach(function(b){
        b.setAttribute('aria-pressed', String(!!d && b.getAttribute('data-decision') === d.decision));
      });
    });
    var text = JSON.stringify({format: doc.format, report: doc.report, decisions: sorted(doc.decisions)}, null, 1);
    pre.textContent = text;
    link.href = 'data:application/json;charset=utf-8,' + encodeURIComponent(text + '\\n');
    document.getElementById('review-count').textContent = String(Object.keys(doc.decisions).length);
  }
  function control(id){
    return controls.filter(function(el){ return el.getAttribute('data-id') === id; })[0];
  }
  function decide(id, verb){
    var el = control(id);
    if (!el) { return; }
    var old = doc.decisions[id];
    mine[id] = true;
    if (verb === 'clear' || (old && old.decision === verb)) { delete doc.decisions[id]; return; }
    doc.decisions[id] = {decision: verb, note: el.querySelector('input.note').value, reviewer: reviewer.value,
                         finding: el.getAttribute('data-finding')};
  }
  controls.forEach(function(el){
    var id = el.getAttribute('data-id');
    el.querySelectorAll('button').forEach(function(b){
      b.addEventListener('click', function(){ decide(id, b.getAttribute('data-decision')); render(); });
    });
    el.querySelector('input.note').addEventListener('input', function(e){
      if (doc.decisions[id]) { doc.decisions[id].note = e.target.value; render(); }
    });
  });
  reviewer.addEventListener('input', function(){
    Object.keys(mine).forEach(function(id){
      if (doc.decisions[id]) { doc.decisions[id].reviewer = reviewer.value; }
    });
    render();
  });
  function fromHash(){
    var params = location.hash.replace(/^#/, '').split('&');
    params.forEach(function(p){
      var eq = p.indexOf('=');
      if (eq < 0) { return; }
      var name = p.slice(0, eq), value = decodeURIComponent(p.slice(eq + 1));
      if (name === 'reviewer') { reviewer.value = value; }
    });
    params.forEach(function(p){
      if (p.indexOf('review=') !== 0) { return; }
      decodeURIComponent(p.slice(7)).split(';').forEach(function(item){
        var c = item.indexOf(':');
        if (c > 0) { decide(item.slice(c + 1), item.slice(0, c)); }
      });
    });
    render();
  }
  window.addEventListener('hashchange', fromHash);
  fromHash();
})();
"""


def _e(v: Any) -> str:
    return html.escape(str(v), quote=True)


def review_cell(finding_id: str, finding: str, note: str = "") -> str:
    """The Accept / Reject controls of one change (moved, missing, new)."""
    return (
        f'<span class="review" data-id="{_e(finding_id)}" data-finding="{_e(finding)}">'
        '<button type="button" class="accept" data-decision="accept">Accept</button>'
        '<button type="button" class="reject" data-decision="reject">Reject</button>'
        f'<input class="note" type="text" placeholder="note" aria-label="note on {_e(finding_id)}" '
        f'value="{_e(note)}"></span>'
    )


def _script_json(doc: dict[str, Any]) -> str:
    """JSON safe inside a <script> element (no '<', '>' or '&' that could end it)."""
    text = json.dumps(doc, ensure_ascii=True)
    return text.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")


def review_panel(report: str, decisions: dict[str, dict[str, Any]]) -> str:
    """The "Review" section: reviewer name, the review.json being built and its download link."""
    data = {"format": REVIEW_FORMAT, "report": report, "decisions": decisions}
    return (
        '<h2 id="review">Review</h2>'
        "<p>Accept or reject each change above; save the file as <code>review.json</code> in this report's folder "
        "(the next night's run and <code>--write-fixed-map</code> read it), or use "
        "<code>mapcheck review REPORT_DIR --accept ID --reject ID</code>.</p>"
        '<p><label>Reviewer <input id="reviewer" type="text" autocomplete="name"></label> &middot; '
        '<span id="review-count">0</span> decisions &middot; '
        '<a id="review-download" download="review.json" href="#review">download review.json</a></p>'
        '<pre id="review-json"></pre>'
        f'<script type="application/json" id="review-data">{_script_json(data)}</script>'
    )
