from __future__ import annotations

import os
from pathlib import Path

import pytest


def realdata_dir() -> Path:
    env = os.environ.get("MAPCHECK_REALDATA")
    return Path(env) if env else Path(__file__).resolve().parents[2].parent / "shared" / "realdata"


@pytest.fixture()
def realdata() -> Path:
    d = realdata_dir()
    if not d.is_dir():
        pytest.skip(f"real data folder {d} is absent (set MAPCHECK_REALDATA)")
    return d
