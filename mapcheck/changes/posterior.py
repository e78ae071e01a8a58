"""The Bayesian per-line test: P(paint present | detections per range bin) with the model's measured rates."""

from __future__ import annotations

import math
from collections.abc import Sequence

from mapcheck.changes.evidence import DetectionRates, Observation
from mapcheck.changes.findings import DecisionParams


def _loglik(bins: Sequence[int], detected: Sequence[bool], rate: Sequence[float]) -> float:
    out = 0.0
    for b, d in zip(bins, detected, strict=True):
        if b >= 0:
            p = min(max(rate[b], 1e-6), 1.0 - 1e-6)
            out += math.log(p) if d else math.log(1.0 - p)
    return out


def posterior(
    bins: Sequence[int], detected: Sequence[bool], rates: DetectionRates, worn: bool = True, extra_llr: float = 0.0
) -> float:
    """P(paint present | per-frame detections) with an even prior.

    "Present" is a mixture: worn paint (``rates.faint_fraction`` of lines) is detected at
    ``rates.faint_recall_factor`` times the bin's recall, so a rarely detected line reads as worn, not gone.
    ``worn=False`` drops that component (for candidate new lines, where rare detections are more likely noise).
    ``extra_llr`` adds independent evidence (log-likelihood ratio present : absent), e.g. the ego's behaviour.
    """
    faint = [r * rates.faint_recall_factor for r in rates.recall]
    l_full = _loglik(bins, detected, rates.recall)
    l_faint = _loglik(bins, detected, faint)
    l_absent = _loglik(bins, detected, rates.false_rate)
    w = rates.faint_fraction if worn else 0.0
    m = max(l_full, l_faint)
    l_present = m + math.log(max((1 - w) * math.exp(l_full - m) + w * math.exp(l_faint - m), 1e-300))
    llr = max(-50.0, min(50.0, l_present - l_absent + extra_llr))
    return 1.0 / (1.0 + math.exp(-llr))


def worn_plausible(obs: Sequence[Observation], rates: DetectionRates, p: DecisionParams) -> bool:
    """Could worn paint explain a line that was never detected? Not when it was missed often within 10 m.

    Worn paint shows up close (tools/measure_faint.py: 0.95 of the bin's recall within 10 m on the validation
    towns; ``close_worn_factor`` assumes half that), so k close misses have probability
    (1 - recall[0] * close_worn_factor)^k if the paint is there; below ``worn_floor_p`` traffic waiting there
    (vehicles also yield at junctions without a line) does not keep the line from "missing".
    """
    k = sum(1 for o in obs if o.bin == 0 and not o.matched)
    r0 = min(max(rates.recall[0] * p.close_worn_factor, 0.0), 1.0)
    return (1.0 - r0) ** k >= p.worn_floor_p
