"""Shared fixtures: paths to the study's published data, headless SDL."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not (SHARED_DATA / "reference_traces.json").exists():
        pytest.skip(f"the study's published data is not at {SHARED_DATA}")
    return SHARED_DATA


@pytest.fixture(scope="session")
def reference_traces(shared_data):
    return json.loads((shared_data / "reference_traces.json").read_text())["episodes"]


def eq4(r: float) -> int:
    """Eq. 4 written out from the paper's intervals — an oracle independent of jaxcross:
    [−3, −1.8] → −2, (−1.8, −0.6] → −1, (−0.6, 0.6) → 0, [0.6, 1.8) → 1, [1.8, 3] → 2."""
    if r <= -1.8:
        return -2
    if r <= -0.6:
        return -1
    if r < 0.6:
        return 0
    if r < 1.8:
        return 1
    return 2
