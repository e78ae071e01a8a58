"""Regression tests for faults from the issue list; each builds its own small, seeded inputs."""
