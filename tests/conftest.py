"""Shared fixtures: paths to the study's published data, headless SDL."""

from __future__ import annotations

import atexit
import json
import os
import shutil
import tempfile
from pathlib import Path

import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")


def _share_compilations() -> None:
    """One JAX persistent compilation cache for the whole test session: the xdist workers and
    every subprocess a test starts (train.py, jaxcross.evaluate, experiment) inherit it, so a
    program compiled once is not compiled again in the next process. The process that creates
    it (the controller) removes it at exit; a cache named by the caller is left alone."""
    if "JAX_COMPILATION_CACHE_DIR" in os.environ:
        return
    folder = tempfile.mkdtemp(prefix="jaxcross-test-jit-")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = folder
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.2")
    atexit.register(shutil.rmtree, folder, ignore_errors=True)


_share_compilations()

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
