"""The simulated town styles (numpy-free, so the CLI can list them without importing the generator).

The ``realistic`` style samples stop-line geometry measured over real Lanelet2 maps by ``tools/map_stats.py``
(docs/simulator.md, "Stop-line geometry of real maps"); the distributions are the knots below, each a tuple of
(percentile, value) pairs read as a piecewise-linear inverse CDF by :func:`inverse_cdf`.
"""

STYLES = (
    "grid",
    "irregular",
    "arterial",
    "curved",
    "suburban",
    "realistic",
)  # append only: the index seeds the generator

Knots = tuple[tuple[float, float], ...]

# setback (m) of the lines not at their lanelet's end (18 % of real lines), capped at 13 m
REAL_SETBACK_M: Knots = ((0, 0.07), (25, 0.45), (50, 2.2), (75, 8.8), (100, 13.0))
REAL_P_SETBACK = 0.15
# degrees off perpendicular of the lines under 9 degrees (the skewed rest comes from the road layout)
REAL_SMALL_SKEW_DEG: Knots = ((0, 0.0), (25, 0.0), (50, 0.34), (75, 1.25), (90, 3.8), (95, 5.7), (100, 8.9))
REAL_SKEW_MIN_DEG, REAL_SKEW_MAX_DEG = 9.0, 38.0
# crosswalk gap beyond the line (m), where there is a crosswalk (17 % of real lines within 10 m)
REAL_CROSSWALK_GAP_M: Knots = ((0, 0.9), (5, 1.2), (25, 1.9), (50, 3.7), (75, 5.7), (95, 8.6), (100, 9.5))
REAL_P_CROSSWALK = 0.16
# lane width (m), from the length per lane of real lines that span their lanes
REAL_LANE_W_M: Knots = ((0, 2.8), (5, 2.85), (25, 3.25), (50, 3.75), (75, 4.0), (95, 4.4), (100, 4.6))
REAL_P_SPLIT = 0.27  # share of multi-lane approaches with one line per lane, touching end to end


def inverse_cdf(u: float, knots: Knots) -> float:
    """The value at quantile ``u`` in [0, 1] of a distribution given by (percentile, value) knots."""
    q = min(max(u, 0.0), 1.0) * 100.0
    for (p0, v0), (p1, v1) in zip(knots[:-1], knots[1:], strict=True):
        if q <= p1:
            return v0 if p1 <= p0 else v0 + (v1 - v0) * (q - p0) / (p1 - p0)
    return knots[-1][1]
