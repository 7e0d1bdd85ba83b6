"""Multi-process training (jaxcross.learn.cluster): bad coordinates are one-line refusals in a
bounded time, two local processes (gloo CPU collectives, loopback coordinator) train the zoo
that one process trains, and process 0 compiles each program for both."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import SMALL_RUN, SMALL_ZOO_GROUP, finished, train_process
from safetensors.numpy import load_file

from jaxcross.learn import cluster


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
    proc = train_process(["--quick", "--out", tmp_path / "run", *flags], devices=1)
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
    proc = train_process(["--quick", "--out", tmp_path / "run", "--coordinator",
                   f"127.0.0.1:{_free_port()}", "--num-processes", "2", "--process-id",
                   process_id, "--cluster-timeout", timeout], devices=1)
    out, err = proc.communicate(timeout=180)
    elapsed = time.monotonic() - started
    assert proc.returncode == 2, err
    assert err.count("\n") == 1 and "did not form within 3 s" in err, err
    # The interpreter's start and JAX's import come on top of the timeout (slow on a loaded
    # machine), but never JAX's own deadline (timeout + JAX_GRACE_S) with its abort.
    assert elapsed < timeout + cluster.JAX_GRACE_S + 60, elapsed


def _two_processes(run_dir: Path, *extra) -> list:
    """Both processes started with the same command (the run folder included) but their id;
    process 1 shows its one line per chunk."""
    coords = ["--coordinator", f"127.0.0.1:{_free_port()}", "--num-processes", "2"]
    shown = {0: SMALL_RUN, 1: SMALL_RUN[:-1]}  # the last flag is --no-progress
    return [train_process([*shown[k], "--out", run_dir, *coords, "--process-id", k, *extra],
                          devices=1) for k in (0, 1)]


def _assert_same_zoo(run_dir: Path, reference: Path) -> None:
    """Bit for bit: the same per-device programs on the same shards, so nothing is reduced in
    another order (only the statistics and selection scores are all-gathered, and a gather
    moves values without arithmetic)."""
    got = load_file(str(run_dir / "zoo.safetensors"))
    want = load_file(str(reference / "zoo.safetensors"))
    assert got.keys() == want.keys()
    for name in want:
        np.testing.assert_array_equal(got[name], want[name], err_msg=name)
    for name in ("manifest.json", "evaluation.json", "metrics.jsonl", "selections.jsonl",
                 "config.json"):
        assert (run_dir / name).read_text() == (reference / name).read_text(), name


@pytest.mark.xdist_group(SMALL_ZOO_GROUP)
def test_two_processes_train_the_single_process_zoo(tmp_path, small_zoo):
    """Two processes of one device each form the same two-device mesh as one process with two
    devices: the same padding, the same phase-2 groups, the same per-device programs."""
    _, out1 = finished(_two_processes(tmp_path / "multi"))
    assert "process 1: base chunk 1/2" in out1 and "process 1: finetune chunk 2/2" in out1
    _assert_same_zoo(tmp_path / "multi", small_zoo)


@pytest.mark.xdist_group(SMALL_ZOO_GROUP)
def test_a_killed_process_and_a_resume_of_both_finish_the_same_zoo(tmp_path, small_zoo):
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
    finished(_two_processes(run_dir, "--resume"))
    _assert_same_zoo(run_dir, small_zoo)


SHARED_PROGRAM = """
import logging, sys
import numpy as np
from jaxcross.learn import cluster
cluster.join(cluster.coordinates(sys.argv[1], 2, int(sys.argv[2])))
shared = cluster.share_compilations()
import jax, jax.numpy as jnp
from jax.sharding import Mesh, NamedSharding, PartitionSpec
said = []
handler = logging.Handler(logging.DEBUG)
handler.emit = lambda record: said.append(record.getMessage())
log = logging.getLogger("jax._src.compiler")
log.setLevel(logging.DEBUG)
log.addHandler(handler)
sharding = NamedSharding(Mesh(np.array(jax.devices()), ("m",)), PartitionSpec("m"))
x = jax.make_array_from_callback((8, 3), sharding, lambda i: np.arange(24.0).reshape(8, 3)[i])
total = jax.jit(lambda a: jnp.tanh(a).sum())(x)
got = any(m.startswith("Waiting for module") for m in said)
sent = any("compiling and sharing module" in m for m in said)
print(shared, sent, got, float(total))
"""


def test_process_0_compiles_each_program_once_for_both():
    """With compilations shared, process 0 compiles the multi-process program and process 1
    receives it instead of compiling it too (JAX's own log says which), and both run it."""
    coordinator = f"127.0.0.1:{_free_port()}"
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=1",
           "JAX_PLATFORMS": "cpu"}
    procs = [subprocess.Popen([sys.executable, "-c", SHARED_PROGRAM, coordinator, str(k)],
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for k in (0, 1)]
    lines = [out.strip().splitlines()[-1].split() for out in finished(procs)]  # gloo talks too
    assert lines[0][:3] == ["True", "True", "False"], lines
    assert lines[1][:3] == ["True", "False", "True"], lines
    total = float(np.tanh(np.arange(24.0)).sum())
    for line in lines:
        assert float(line[3]) == pytest.approx(total, rel=1e-6)
