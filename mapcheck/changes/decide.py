"""Decisions: confirmed | moved | missing | new | unobserved, each with a confidence.

Per map stop line, each observation in range bin b is a Bernoulli trial: detected "here" (matched within
``moved_threshold_m`` of the map line) or not. With the model's measured per-bin recall r_b and false rate f_b
(``DetectionRates``), "the paint is here" is a mixture of intact paint (detected with r_b) and worn paint
(detected with r_b times a factor), "it is not" has detections at f_b; the posterior with an even prior is the
logistic of the log-likelihood ratio. The same test on the matches with a consistent offset beyond the
threshold gives "moved"; a line with a posterior under ``1 - decide_p`` is "missing"; too little evidence
either way is "unobserved".
Unmatched detections are clustered across frames (midpoints within ``cluster_radius_m`` and orientation
within ``cluster_angle_deg``); a cluster is tested against the frames in which its place was in view and
becomes "new". A line that would be "missing" but at which traffic was seen waiting stays "unobserved" (worn
paint, not a removed line); likewise a rarely detected candidate at which traffic waits is tested as worn
paint. The ego's own driving is evidence too: each time it drove over a line that a sign governs (and no light
or crosswalk) without slowing below ``drive_through_mps`` over the approach, the likelihood ratio
present : absent is multiplied by ``p_through_present / p_through_absent`` (at most ``max_through_evidence``
times), so a never-detected sign line the ego did not stop at reads as gone. A missing map line with a new
cluster of the same orientation within ``pair_radius_m`` is one "moved" finding, not a missing and a new.
"""

from __future__ import annotations

from mapcheck.changes.evidence import DetectionRates, EvidenceAccumulator
from mapcheck.changes.findings import DecisionParams, Finding
from mapcheck.changes.map_lines import line_finding
from mapcheck.changes.new_lines import distinct_new, new_findings, pair_moved, place_new


def decide(
    acc: EvidenceAccumulator, rates: DetectionRates | None = None, params: DecisionParams | None = None
) -> list[Finding]:
    """All findings: one per map stop line, plus new lines; deterministic order (map lines by id, then new)."""
    rates = rates or DetectionRates()
    p = params or DecisionParams()
    findings = {sid: line_finding(sid, acc, rates, p) for sid in sorted(acc.observations)}
    new = distinct_new(new_findings(acc, rates, p), findings, p)
    pair_moved(findings, new, p)
    return list(findings.values()) + place_new(acc, new)
