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
         "--suite-episodes", "0", "--no-progress"]
"""Two chunks per phase, selection after each, evaluation and export: a real two-phase run."""


def test_two_processes_train_the_single_process_zoo(tmp_path):
    """Two processes of one device each form the same two-device mesh as one process with two
    devices: the same padding, the same phase-2 groups, the same per-device programs."""
    port = _free_port()
    coords = ["--coordinator", f"127.0.0.1:{port}", "--num-processes", "2"]
    first = _train([*SMALL, "--out", tmp_path / "multi", *coords, "--process-id", 0],
                   devices=1)
    second = _train([*SMALL[:-1], "--out", tmp_path / "ignored", *coords, "--process-id", 1],
                    devices=1)
    out1, err1 = second.communicate(timeout=900)
    out0, err0 = first.communicate(timeout=900)
    assert first.returncode == 0, err0[-2000:]
    assert second.returncode == 0, err1[-2000:]
    assert "process 1: base chunk 1/2" in out1 and "process 1: finetune chunk 2/2" in out1
    assert not (tmp_path / "ignored").exists()  # process 1 writes nothing

    single = _train([*SMALL, "--out", tmp_path / "single"], devices=2)
    _, err = single.communicate(timeout=900)
    assert single.returncode == 0, err[-2000:]

    multi = load_file(str(tmp_path / "multi" / "zoo.safetensors"))
    one = load_file(str(tmp_path / "single" / "zoo.safetensors"))
    assert multi.keys() == one.keys()
    for name in one:
        np.testing.assert_array_equal(multi[name], one[name], err_msg=name)
    for name in ("manifest.json", "evaluation.json", "metrics.jsonl", "config.json"):
        assert (tmp_path / "multi" / name).read_text() == (tmp_path / "single" / name).read_text()
