"""Change detection: evidence per map stop line and per unmatched cluster, traffic, findings and decisions."""

from mapcheck.changes.decide import decide
from mapcheck.changes.evidence import DetectionRates, EvidenceAccumulator, FrameDetections
from mapcheck.changes.findings import DecisionParams, Finding

__all__ = ["DecisionParams", "DetectionRates", "EvidenceAccumulator", "Finding", "FrameDetections", "decide"]
