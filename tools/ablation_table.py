"""Markdown rows of the ablation runs (tools/ablate.sh): one row per WORK/ablate/<row>/eval.json.

    .venv/bin/python tools/ablation_table.py WORK_DIR [row ...]

Each cell is "P / R / **F1** % / MAE m" per range bin (docs/results.md's ablation table quotes the F1); the
threshold each row was evaluated at (tuned on the validation towns) is named beside it.
"""

from __future__ import annotations

import argparse
import json
import tomllib
from pathlib import Path

LABELS = {
    "SED": "S+E+D", "S": "S", "SE": "S+E", "SD": "S+D", "GM": "GM-only", "LI": "LI-only",
    "noELE": "all-ELE", "noLI": "all-LI", "noGM": "all-GM", "noOCC": "all-OCC", "noSEM": "all-SEM", "noTH": "all-TH",
}


def cell(b: dict[str, float | None]) -> str:
    def pct(v: float | None) -> str:
        return "-" if v is None else f"{100 * v:.1f}"

    mae = b.get("mae_m")
    return f"{pct(b.get('precision'))} / {pct(b.get('recall'))} / **{pct(b.get('f1'))}** / " + (
        "-" if mae is None else f"{mae:.2f}"
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("work", type=Path)
    ap.add_argument("rows", nargs="*", default=list(LABELS))
    a = ap.parse_args()
    for row in a.rows:
        d = a.work / "ablate" / row
        ev = d / "eval.json"
        if not ev.is_file():
            print(f"| ours {LABELS.get(row, row)} | not run |")
            continue
        bins = json.loads(ev.read_text(encoding="utf-8"))["bins"]
        thr = tomllib.loads((d / "threshold.toml").read_text(encoding="utf-8"))["model"]["threshold"]
        print(f"| ours {LABELS.get(row, row)} (5-epoch recipe, t={thr}) | " + " | ".join(cell(b) for b in bins) + " |")


if __name__ == "__main__":
    main()
