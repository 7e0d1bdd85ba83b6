"""Multi-process training (jaxcross.learn.cluster): bad coordinates are one-line refusals in a
bounded time, and two local processes (gloo CPU collectives, loopback coordinator) train the
zoo that one process trains."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from safetensors.numpy import load_file

from jaxcross.learn import cluster

ROOT = Path(__file__).resolve().parents[1]


def _train(args, devices: int, **kw) -> subprocess.Popen:
    env = {**os.environ, "XLA_FLAGS": f"--xla_force_host_platform_device_count={devices}",
           "JAX_PLATFORMS": "cpu"}
    return subprocess.Popen([sys.executable, "train.py", *map(str, args)], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("flags, says", [
    (["--coordinator", "127.0.0.1", "--num-processes", "2", "--process-id", "0"],
     "is not HOST:PORT"),
    (["--coordinator", "127.0.0.1:70000", "--num-processes", "2", "--process-id", "0"],
     "not in 1..65535"),
    (["--coordinator", "127.0.0.1:5000", "--num-processes", "2", "--process-id", "2"],
     "out of range"),
    (["--coordinator", "127.0.0.1:5000", "--num-processes", "0", "--process-id", "0"],
     "at least 1"),
    (["--num-processes", "2"], "needs --coordinator, --process-id"),
    (["--cluster", "lsf"], "is not one of"),
])
def test_bad_coordinates_are_one_line_refusals(tmp_path, flags, says):
    proc = _train(["--quick", "--out", tmp_path / "run", *flags], devices=1)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 2, err
    assert err.count("\n") == 1 and err.startswith("error: ") and says in err, err
    assert not (tmp_path / "run").exists()


def test_coordinates_from_flags_or_environment():
    assert cluster.coordinates(None, None, None, environ={}) is None
    c = cluster.coordinates(None, 2, 1, environ={"JAX_COORDINATOR_ADDRESS": "[::1]:1234"})
    assert (c.coordinator, c.num_processes, c.process_id) == ("[::1]:1234", 2, 1)
    detected = cluster.coordinates(None, None, None, "slurm", environ={})
    assert detected.method == "slurm" and detected.num_processes is None


@pytest.mark.parametrize("process_id", [0, 1])
def test_a_cluster_that_does_not_form_fails_in_bounded_time(tmp_path, process_id):
    """Process 1 finds no coordinator; process 0 serves one that its peer never joins. JAX's
    client would abort with a C++ stack trace at its deadline: ours is one line first."""
    timeout = 3
    started = time.monotonic()
    proc = _train(["--quick", "--out", tmp_path / "run", "--coordinator",
                   f"127.0.0.1:{_free_port()}", "--num-processes", "2", "--process-id",
                   process_id, "--cluster-timeout", timeout], devices=1)
    out, err = proc.communicate(timeout=180)
    elapsed = time.monotonic() - started
    assert proc.returncode == 2, err
    assert err.count("\n") == 1 and "did not form within 3 s" in err, err
    # The interpreter's start and JAX's import come on top of the timeout (slow on a loaded
    # machine), but never JAX's own deadline (timeout + JAX_GRACE_S) with its abort.
    assert elapsed < timeout + cluster.JAX_GRACE_S + 60, elapsed


SMALL = ["--quick", "--seed", "0", "--base-iterations", "250", "--finetune-iterations", "250",
         "--chunk-iterations", "125", "--select-episodes", "2", "--eval-episodes", "2",
         "--suite-episodes", "0", "--checkpoint-every-s", "0", "--no-progress"]
"""Two chunks per phase, selection after each, evaluation and export: a real two-phase run."""


def _two_processes(run_dir: Path, *extra) -> tuple[subprocess.Popen, subprocess.Popen]:
    """Both processes started with the same command (the run folder included) but their id;
    process 1 shows its one line per chunk."""
    coords = ["--coordinator", f"127.0.0.1:{_free_port()}", "--num-processes", "2"]
    return (_train([*SMALL, "--out", run_dir, *coords, "--process-id", 0, *extra], devices=1),
            _train([*SMALL[:-1], "--out", run_dir, *coords, "--process-id", 1, *extra],
                   devices=1))


def _finished(procs) -> list[str]:
    outs = []
    for proc in reversed(procs):
        out, err = proc.communicate(timeout=900)
        assert proc.returncode == 0, err[-2000:]
        outs.insert(0, out)
    return outs


@pytest.fixture(scope="module")
def single(tmp_path_factory) -> Path:
    """The reference: one process with two devices, the mesh the two processes form."""
    run_dir = tmp_path_factory.mktemp("single") / "run"
    _finished([_train([*SMALL, "--out", run_dir], devices=2)])
    return run_dir


def _assert_same_zoo(run_dir: Path, reference: Path) -> None:
    """Bit for bit: the same per-device programs on the same shards, so nothing is reduced in
    another order (only the statistics and selection scores are all-gathered, and a gather
    moves values without arithmetic)."""
    got = load_file(str(run_dir / "zoo.safetensors"))
    want = load_file(str(reference / "zoo.safetensors"))
    assert got.keys() == want.keys()
    for name in want:
        np.testing.assert_array_equal(got[name], want[name], err_msg=name)
    for name in ("manifest.json", "evaluation.json", "metrics.jsonl", "config.json"):
        assert (run_dir / name).read_text() == (reference / name).read_text(), name


@pytest.mark.xdist_group("single-process-reference")  # one reference run per test session
def test_two_processes_train_the_single_process_zoo(tmp_path, single):
    """Two processes of one device each form the same two-device mesh as one process with two
    devices: the same padding, the same phase-2 groups, the same per-device programs."""
    _, out1 = _finished(_two_processes(tmp_path / "multi"))
    assert "process 1: base chunk 1/2" in out1 and "process 1: finetune chunk 2/2" in out1
    _assert_same_zoo(tmp_path / "multi", single)


@pytest.mark.xdist_group("single-process-reference")
def test_a_killed_process_and_a_resume_of_both_finish_the_same_zoo(tmp_path, single):
    """Process 1 is killed after phase 2's first chunk (a checkpoint every chunk); process 0
    then stops with one line instead of waiting for its peer for ever; both restarted with
    --resume finish the zoo of the uninterrupted run."""
    run_dir = tmp_path / "run"
    first, second = _two_processes(run_dir, "--checkpoint-every-s", 0)
    for line in second.stdout:
        if "finetune chunk 1/2" in line:
            second.kill()
            break
    second.wait(timeout=60)
    _, err = first.communicate(timeout=cluster.PEER_LOST_S + 120)
    assert first.returncode == cluster.LOST_PEER_STATUS, err[-2000:]
    assert err.count("\n") == 1 and "lost a peer process" in err and "--resume" in err, err
    assert (run_dir / "checkpoints" / "finetune").is_dir()
    _finished(_two_processes(run_dir, "--resume"))
    _assert_same_zoo(run_dir, single)
