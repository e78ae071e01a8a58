"""The paper's result tables as data (fractions 0-1, MAE in metres; bins 0-10 ... 40-50 m)."""

from __future__ import annotations

from collections.abc import Sequence

from mapcheck.detect.bins import BIN_EDGES_M
from mapcheck.errors import InputError
from mapcheck.evaluation.metrics import BinScores, format_table


def _row(values: Sequence[float | None]) -> tuple[BinScores, ...]:
    """Paper numbers, flattened per bin as (P%, R%, F1%, MAE m) -> BinScores in fractions."""
    out = []
    for b in range(5):
        p, r, f, e = values[4 * b : 4 * b + 4]
        out.append(
            BinScores(
                (BIN_EDGES_M[b], BIN_EDGES_M[b + 1]),
                None if p is None else round(p / 100.0, 6),
                None if r is None else round(r / 100.0, 6),
                None if f is None else round(f / 100.0, 6),
                e,
            )
        )
    return tuple(out)


def _fm_row(values: Sequence[float]) -> tuple[BinScores, ...]:
    """Leave-one-out rows report only (F1%, MAE m) per bin."""
    flat: list[float | None] = []
    for b in range(5):
        flat += [None, None, values[2 * b], values[2 * b + 1]]
    return _row(flat)


# The paper's three tables, transcribed from the .tex (fractions 0-1, MAE in metres; bins 0-10 ... 40-50 m).
PAPER_TABLES: dict[str, dict[str, tuple[BinScores, ...]]] = {
    "joint_learning": {
        "S": _row(
            [
                85.5,
                74.9,
                80.0,
                0.32,
                83.7,
                67.3,
                74.7,
                0.48,
                82.7,
                63.8,
                72.0,
                0.48,
                74.5,
                57.8,
                65.2,
                0.54,
                67.3,
                51.4,
                58.3,
                0.72,
            ]
        ),  # fmt: skip
        "S+E": _row(
            [
                93.4,
                75.9,
                83.8,
                0.29,
                80.9,
                71.5,
                76.0,
                0.34,
                81.0,
                70.7,
                75.5,
                0.56,
                71.8,
                63.7,
                67.4,
                0.57,
                67.5,
                51.6,
                58.6,
                0.66,
            ]
        ),  # fmt: skip
        "S+D": _row(
            [
                93.7,
                77.4,
                84.8,
                0.36,
                81.3,
                73.5,
                77.2,
                0.30,
                82.0,
                71.3,
                76.3,
                0.48,
                67.7,
                58.8,
                63.0,
                0.52,
                62.7,
                45.9,
                53.8,
                0.62,
            ]
        ),  # fmt: skip
        "S+E+D": _row(
            [
                94.1,
                79.4,
                86.1,
                0.26,
                83.8,
                77.4,
                80.6,
                0.28,
                80.1,
                72.1,
                76.0,
                0.47,
                74.7,
                66.0,
                70.1,
                0.48,
                62.8,
                56.2,
                60.3,
                0.54,
            ]
        ),  # fmt: skip
    },
    "single_sensor": {
        "GM-only": _row(
            [
                82.3,
                69.0,
                75.1,
                0.54,
                78.5,
                65.8,
                71.6,
                0.42,
                75.5,
                46.8,
                57.8,
                0.76,
                55.6,
                29.8,
                38.9,
                0.99,
                27.1,
                22.1,
                24.3,
                1.34,
            ]
        ),  # fmt: skip
        "LI-only": _row(
            [
                85.1,
                65.1,
                73.9,
                0.32,
                83.1,
                64.2,
                72.0,
                0.35,
                86.1,
                64.0,
                71.3,
                0.49,
                74.5,
                57.8,
                65.1,
                0.50,
                62.5,
                39.5,
                48.4,
                0.45,
            ]
        ),  # fmt: skip
    },
    "leave_one_out": {
        "all-ELE": _fm_row([80.4, 0.32, 79.4, 0.36, 75.2, 0.42, 67.5, 0.53, 55.0, 0.57]),
        "all-LI": _fm_row([81.7, 0.50, 80.0, 0.56, 66.8, 0.74, 61.9, 0.89, 48.3, 0.91]),
        "all-GM": _fm_row([81.9, 0.32, 76.6, 0.30, 71.7, 0.45, 69.6, 0.50, 58.7, 0.50]),
        "all-OCC": _fm_row([82.2, 0.29, 81.4, 0.28, 72.7, 0.50, 67.2, 0.44, 44.7, 0.56]),
        "all-SEM": _fm_row([84.9, 0.30, 78.7, 0.34, 75.3, 0.49, 67.3, 0.56, 59.6, 0.53]),
        "all-TH": _fm_row([81.8, 0.34, 77.8, 0.34, 75.6, 0.37, 69.5, 0.58, 55.4, 0.54]),
    },
}


def paper_table(name: str) -> str:
    """One of the paper's tables (``joint_learning``, ``single_sensor``, ``leave_one_out``) formatted."""
    if name not in PAPER_TABLES:
        raise InputError(f"unknown paper table {name!r}", hint=f"choose one of {', '.join(PAPER_TABLES)}")
    return format_table(PAPER_TABLES[name], columns="FM" if name == "leave_one_out" else "PRFM")

