"""Joining a multi-process JAX cluster (``jax.distributed``) before anything else touches JAX.

A zoo run is one process, or N cooperating ones (one per host, or several on one host) that
form one JAX runtime: ``jax.devices()`` is then every process's devices and the trainer's model
axis is sharded across all of them. The coordinates are the standard ones of
``jax.distributed.initialize``: the coordinator's ``HOST:PORT`` (process 0 serves it), the
number of processes and this process's id, from the command line, from
``JAX_COORDINATOR_ADDRESS``, or detected from the cluster (Slurm, Open MPI, mpi4py,
Kubernetes, Cloud TPU) with ``--cluster``.

Why a watchdog thread: when the coordinator cannot be reached, or a process never arrives,
JAX's C++ client does not raise — it aborts the whole process with a stack trace once its
deadline passes. So the call runs in a thread under a deadline of our own, shorter than
JAX's, and the C++ runtime's messages during the wait are silenced: a failed join is one line
on stderr and exit status 2, after at most ``timeout_s`` seconds.

Once joined, ``share_compilations`` has process 0 compile each program that spans the
processes and send it to the others, instead of every process compiling it too.

No JAX import at module level: ``jaxcross.train`` parses and checks the coordinates first.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import platform
import sys
import threading
from typing import NoReturn

import numpy as np

CLUSTER_METHODS = ("auto", "slurm", "ompi", "mpi4py", "k8s", "gcetpu", "gketpu")
"""``--cluster`` values: "auto" tries every detector JAX has; the others name one of them."""
DEFAULT_TIMEOUT_S = 60.0
"""How long a process waits for the whole cluster to form."""
JAX_GRACE_S = 30
"""JAX's own deadline is this much later than ours, so ours always fires first."""
PEER_LOST_S = 100
"""JAX's heartbeat timeout: a process silent this long counts as dead. A collective with a
dead peer usually fails at once (gloo sees the socket close), so this bounds only the rare
stretch with no collective."""
LOST_PEER_STATUS = 3
"""Exit status of a process whose cluster lost a member (2 is a refusal before any work)."""


class ClusterError(ValueError):
    """Coordinates that cannot form a cluster; the message is one line."""


@dataclasses.dataclass(frozen=True)
class Coordinates:
    """Where this process stands in the cluster; None fields are left to JAX's detection."""

    coordinator: str | None
    num_processes: int | None
    process_id: int | None
    method: str | None = None  # a CLUSTER_METHODS name, or None (no detection asked for)
    timeout_s: float = DEFAULT_TIMEOUT_S


def parse_address(text: str) -> str:
    """``HOST:PORT`` (``[v6]:PORT`` for an IPv6 literal) checked: a host and a port in
    1..65535. ClusterError otherwise."""
    host, sep, port = text.rpartition(":")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    if not sep or not host or any(c.isspace() for c in host) or not port.isdigit():
        raise ClusterError(f"coordinator {text!r} is not HOST:PORT")
    if not 1 <= int(port) <= 65535:
        raise ClusterError(f"coordinator port {port} is not in 1..65535")
    return text


def coordinates(coordinator: str | None, num_processes: int | None, process_id: int | None,
                method: str | None = None, timeout_s: float = DEFAULT_TIMEOUT_S,
                environ=os.environ) -> Coordinates | None:
    """The checked coordinates of a multi-process run, or None for a plain single-process
    one (no flag given and no ``JAX_COORDINATOR_ADDRESS``). ClusterError says what is wrong.
    Without ``method``, every coordinate must be known (given, or the address from the
    environment): JAX's detection fills the rest only where a cluster was asked for."""
    coordinator = coordinator or environ.get("JAX_COORDINATOR_ADDRESS") or None
    if coordinator is None and num_processes is None and process_id is None and method is None:
        return None
    if method is not None and method not in CLUSTER_METHODS:
        raise ClusterError(f"--cluster {method!r} is not one of {', '.join(CLUSTER_METHODS)}")
    if not timeout_s > 0:
        raise ClusterError(f"--cluster-timeout must be > 0 seconds, got {timeout_s}")
    if coordinator is not None:
        parse_address(coordinator)
    if num_processes is not None and num_processes < 1:
        raise ClusterError(f"--num-processes must be at least 1, got {num_processes}")
    if process_id is not None and process_id < 0:
        raise ClusterError(f"--process-id must be at least 0, got {process_id}")
    if None not in (num_processes, process_id) and process_id >= num_processes:
        raise ClusterError(f"--process-id {process_id} is out of range for --num-processes "
                           f"{num_processes} (0..{num_processes - 1})")
    if method is None:
        missing = [name for name, value in (("--coordinator", coordinator),
                                            ("--num-processes", num_processes),
                                            ("--process-id", process_id)) if value is None]
        if missing:
            raise ClusterError(f"a multi-process run needs {', '.join(missing)} too (or "
                               f"--cluster auto to detect them)")
    return Coordinates(coordinator, num_processes, process_id, method, timeout_s)


def join(coords: Coordinates) -> None:
    """``jax.distributed.initialize`` with CPU collectives over gloo, under ``coords.timeout_s``
    (call before any other JAX call). ClusterError, one line, when the cluster does not form in
    time or JAX refuses the coordinates; a failed join leaves the process unusable for JAX, so
    the caller exits (``jaxcross.train`` with status 2)."""
    import jax

    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    failure: list[BaseException] = []

    def initialize():
        try:
            jax.distributed.initialize(
                coordinator_address=coords.coordinator, num_processes=coords.num_processes,
                process_id=coords.process_id,
                cluster_detection_method=None if coords.method in (None, "auto") else coords.method,
                initialization_timeout=int(coords.timeout_s) + JAX_GRACE_S,
                heartbeat_timeout_seconds=PEER_LOST_S)
        except BaseException as err:  # noqa: BLE001 — reported as the one line below
            failure.append(err)

    where = describe(coords)
    with _QuietStderr() as quiet:
        worker = threading.Thread(target=initialize, name="jax-distributed-init", daemon=True)
        worker.start()
        worker.join(coords.timeout_s)
        if worker.is_alive() or failure:
            quiet.keep()
    if worker.is_alive():
        raise ClusterError(f"the cluster did not form within {coords.timeout_s:g} s ({where}): "
                           f"is the coordinator up and reachable, and did every process start?")
    if failure:
        reason = (str(failure[0]).strip().splitlines() or [type(failure[0]).__name__])[0]
        raise ClusterError(f"cannot join the cluster ({where}): {reason}")


def share_compilations() -> bool:
    """Compile each multi-process program once, on process 0, and hand the executable to the
    others (JAX's ``jax_share_binary_between_hosts``); True when on. Call after ``join``.

    Without it every process compiles every program of the run itself: on N hosts that is N
    times the same work, and on one machine the processes compile at once on the same cores.
    On the CPU backend JAX's switch alone does nothing: the programs' cache keys carry the
    topology fingerprint of the *local* process, so no two processes' keys match and each
    waits for a program nobody sends. Here the key names the devices' kinds instead (JAX's own
    fallback for backends without a topology; the compile options in the key name which
    devices), and the hosts' identity (machine, CPU model and features, JAX and jaxlib
    versions), which the local fingerprint stood for, is checked alike on every process first.
    A cluster of unlike hosts, another backend, or a JAX without these internals compiles per
    process as before."""
    import jax

    if jax.process_count() == 1 or jax.default_backend() != "cpu":
        return False
    try:
        from jax._src import cache_key
        hash_devices = cache_key._hash_devices
        cache_key._hash_accelerator_config  # noqa: B018 — the hook replaced below must exist
    except (ImportError, AttributeError):
        return False
    from jax.experimental import multihost_utils

    mine = np.frombuffer(hashlib.sha256(_host_identity().encode()).digest(), np.uint8)
    every = np.asarray(multihost_utils.process_allgather(mine))
    if not (every == mine).all():
        return False
    cache_key._hash_accelerator_config = hash_devices
    jax.config.update("jax_share_binary_between_hosts", True)
    return True


def _host_identity() -> str:
    """What a compiled CPU program depends on besides the program: the machine, the CPU's
    model and instruction-set flags, and the JAX and jaxlib versions."""
    import jax
    import jaxlib

    try:
        with open("/proc/cpuinfo") as info:
            cpu = "".join(sorted({line for line in info
                                  if line.startswith(("model name", "flags"))}))
    except OSError:
        cpu = platform.processor()
    return "\n".join([platform.machine(), cpu, jax.__version__, jaxlib.__version__])


def exit_lost_peer(err: BaseException, process_id: int, run_dir) -> NoReturn:
    """End this process after its part of a multi-process run failed — almost always a
    collective or barrier (gloo's, or orbax's checkpoint barrier) that lost a peer process:
    one line, then ``os._exit``. The normal exit would wait in JAX's shutdown barrier for the
    dead peer and then abort with a C++ stack trace."""
    first = (str(err).strip().splitlines() or [""])[0]
    reason = f"{type(err).__name__}: {first}" if first else type(err).__name__
    print(f"error: process {process_id} stopped, most likely because it lost a peer process "
          f"({reason}); the checkpoints in {run_dir} are whole: restart every process with "
          f"--resume --out {run_dir}", file=sys.stderr, flush=True)
    sys.stdout.flush()
    os._exit(LOST_PEER_STATUS)


def describe(coords: Coordinates) -> str:
    """The coordinates as the error lines name them."""
    shown = lambda v: "detected" if v is None else v  # noqa: E731
    return (f"coordinator {shown(coords.coordinator)}, process {shown(coords.process_id)} of "
            f"{shown(coords.num_processes)}")


class _QuietStderr:
    """File descriptor 2 to /dev/null while the C++ runtime waits (its retry messages would
    bury the one line), and back afterwards. After ``keep()`` (a failed join) it stays there,
    for the runtime's shutdown messages too, and ``sys.stderr`` writes to the real stderr."""

    def __enter__(self):
        sys.stderr.flush()
        self._saved = os.dup(2)
        self._kept = False
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, 2)
        os.close(null)
        return self

    def keep(self) -> None:
        self._kept = True

    def __exit__(self, *exc):
        if self._kept:
            sys.stderr = os.fdopen(self._saved, "w", buffering=1)
        else:
            os.dup2(self._saved, 2)
            os.close(self._saved)
        return False
