"""The simulated town styles (numpy-free, so the CLI can list them without importing the generator)."""

STYLES = ("grid", "irregular", "arterial", "curved", "suburban")  # append only: the index seeds the generator
