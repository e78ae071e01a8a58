"""Change detection: evidence per map stop line and per unmatched cluster, across frames and logs."""

from mapcheck.changes.decide import Finding, decide
from mapcheck.changes.evidence import DetectionRates, EvidenceAccumulator, FrameDetections

__all__ = ["DetectionRates", "EvidenceAccumulator", "Finding", "FrameDetections", "decide"]
