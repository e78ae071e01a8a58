"""Evaluation: range-binned metrics, the paper's tables as data, log evaluation, change scoring, the demo."""
