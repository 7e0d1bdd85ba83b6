"""Shared fixtures: paths to the study's published data, headless SDL."""

from __future__ import annotations

import ast
import atexit
import gc
import json
import os
import shutil
import subprocess
import sys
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

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = ROOT.parent / "shared" / "data"

SMALL_RUN = ["--quick", "--seed", "0", "--base-iterations", "250", "--finetune-iterations", "250",
             "--chunk-iterations", "125", "--select-episodes", "2", "--eval-episodes", "2",
             "--suite-episodes", "0", "--checkpoint-every-s", "0", "--no-progress"]
"""A real two-phase zoo run at the smallest budget: two chunks per phase, a selection after
each, evaluation and export."""
SMALL_ZOO_GROUP = "small-zoo"
"""The xdist group of every test that takes ``small_zoo``: one worker, so the run is made once."""


def parse_source(path: Path) -> ast.Module:
    """``path`` parsed, with the garbage collector held off: CPython 3.11's AST conversion keeps
    its recursion depth in interpreter state, and a finalizer that runs inside it and formats a
    traceback (3.11 parses the line to place the carets) breaks it with "AST constructor recursion
    depth mismatch" (CPython gh-106905). orbax leaves such finalizers behind when a restore of a
    damaged checkpoint fails: asyncio tasks whose exceptions nobody retrieved."""
    text = path.read_text(encoding="utf-8")
    gc.disable()
    try:
        return ast.parse(text, filename=str(path))
    finally:
        gc.enable()


def train_process(args, devices: int, **kw) -> subprocess.Popen:
    """``python train.py ARGS`` on ``devices`` host CPU devices, its output piped as text."""
    env = {**os.environ, "XLA_FLAGS": f"--xla_force_host_platform_device_count={devices}",
           "JAX_PLATFORMS": "cpu"}
    return subprocess.Popen([sys.executable, "train.py", *map(str, args)], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def finished(procs) -> list[str]:
    """Each process's stdout once all have exited 0 (the last started is waited for first)."""
    outs = []
    for proc in reversed(procs):
        out, err = proc.communicate(timeout=900)
        assert proc.returncode == 0, err[-2000:]
        outs.insert(0, out)
    return outs


@pytest.fixture(scope="session")
def small_zoo(tmp_path_factory) -> Path:
    """The ``SMALL_RUN`` zoo of one process with two devices (the mesh two one-device processes
    form), shared by the tests that need a trained zoo."""
    run_dir = tmp_path_factory.mktemp("small-zoo") / "run"
    finished([train_process([*SMALL_RUN, "--out", run_dir], devices=2)])
    return run_dir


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
