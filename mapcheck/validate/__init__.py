"""Validation of a map against logs: per-log processing, the result cache, and the whole run."""
