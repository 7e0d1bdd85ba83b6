"""What a multi-process zoo run sends between processes, timed on two local processes (gloo
CPU collectives over loopback, one XLA device each); prints JSON.

A training run's only cross-process traffic is all-gathers of results (``sharding.gather``):
the chunk statistics every chunk (a few numbers per model), and the online weights of every
model at each best-weights selection and at the end of a phase (26 KB per 14→64→64→25 net).
Training itself, selection rollouts and evaluation run on each process's own shards. This
times ``process_allgather`` of those payloads for a range of model counts, so the README's
scaling table can say what grows with the zoo and what stays flat with the hosts; and, for two
trees the runner gathers as they are (a chunk's 7 statistics of 128 models; a selection
batch's 30 accumulators of 16 models × 2 × 192 episodes), ``process_allgather`` of the tree
(one program per leaf) against ``sharding.gather`` (one program for the tree).

    python benchmarks/cluster_comm.py [--repeats 5]

It starts its two processes itself (``--process-id`` is internal).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time

NET_FLOATS = 14 * 64 + 64 + 64 * 64 + 64 + 64 * 25 + 25  # one 14→64→64→25 MLP
STATS_FLOATS = 8  # episodes, goal, collision, time-out rates, return, loss, ... per model
MODELS = (128, 1280, 5120)


def _worker(port: int, process_id: int, repeats: int) -> None:
    import jax
    import numpy as np
    from jax.experimental import multihost_utils
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(f"127.0.0.1:{port}", num_processes=2, process_id=process_id)
    mesh = Mesh(np.array(jax.devices()), ("model",))
    sharding = NamedSharding(mesh, PartitionSpec("model"))

    def placed(shape: tuple) -> jax.Array:
        host = np.ones(shape, np.float32)
        return jax.make_array_from_callback(shape, sharding, lambda index: host[index])

    def best_s(call, arg) -> float:
        """The fastest of ``repeats`` calls, after one that compiles and warms up."""
        call(arg)
        best = float("inf")
        for _ in range(repeats):
            t = time.perf_counter()
            call(arg)
            best = min(best, time.perf_counter() - t)
        return best

    from jaxcross.learn.sharding import gather

    per_leaf = lambda tree: multihost_utils.process_allgather(tree, tiled=True)  # noqa: E731
    seconds = lambda models, floats: best_s(per_leaf, placed((models, floats)))  # noqa: E731
    tree_ms = lambda fn, leaves, shape: round(  # noqa: E731
        1e3 * best_s(fn, [placed(shape) for _ in range(leaves)]), 2)
    trees = [{"what": what, "leaves": leaves, "shape": list(shape),
              "per_leaf_ms": tree_ms(per_leaf, leaves, shape),
              "one_program_ms": tree_ms(gather, leaves, shape)}
             for what, leaves, shape in (("chunk statistics", 7, (128,)),
                                         ("selection accumulators", 30, (16, 2, 192)))]
    rows = [{"models": m, "stats_ms": round(1e3 * seconds(m, STATS_FLOATS), 3),
             "weights_mb": round(m * NET_FLOATS * 4 / 1e6, 1),
             "weights_ms": round(1e3 * seconds(m, NET_FLOATS), 2)} for m in MODELS]
    if process_id == 0:
        print(json.dumps({"processes": 2, "transport": "gloo over loopback", "rows": rows,
                          "trees": trees},
                         indent=1))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--port", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--process-id", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.process_id is not None:
        _worker(args.port, args.process_id, args.repeats)
        return
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=1",
           "JAX_PLATFORMS": "cpu"}
    procs = [subprocess.Popen([sys.executable, __file__, "--port", str(port), "--process-id",
                               str(k), "--repeats", str(args.repeats)], env=env)
             for k in (0, 1)]
    sys.exit(max(p.wait(timeout=600) for p in procs))


if __name__ == "__main__":
    main()
