"""Wall time of one zoo run on one process with two XLA devices against the same run on two local
processes (one device each, pinned to their own core with ``taskset``; with ``--unpinned``
also the two processes unpinned, after the pinned ones), with the timeline that says where
they differ; prints JSON.

For each layout: the run's wall time; per process the start-up (to the first chunk call), and
per phase the first chunk call (tracing, compilation and one chunk), the steady time of a chunk
(the mean of the others, each timed to ``block_until_ready``) and the phases' ends; the finish
(evaluation, export, figures) is the time from the last chunk to the exit. Chunk calls are timed
by wrapping the learner's chunk function in the worker process, the way a profiler would; the
run itself is ``jaxcross.train``'s, unchanged.

    python benchmarks/cluster_wall.py [--unpinned] [-- TRAIN_FLAGS ...]

The default flags are the default configuration cut to 10,000 phase-1 and 4,000 phase-2
iterations without selection (the README's comparison); flags after ``--`` go after them, so
``-- --select-episodes 192`` and so on replace or add flags (until stop 32 they replaced the
whole cut, iterations included). ``-- --default`` runs
the full default zoo (about half an hour per layout here). Needs Linux (``taskset``) and at
least 2 cores.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CUT = ["--base-iterations", "10000", "--finetune-iterations", "4000", "--select-episodes", "0",
       "--eval-episodes", "1", "--suite-episodes", "0"]
MARK = "CLUSTER_WALL"


def _worker(train_args: list[str]) -> int:
    """``jaxcross.train.main`` with every chunk call timed to stderr, one JSON line each."""
    import jax

    from jaxcross.learn import runner, trainer
    from jaxcross.train import main

    t0 = time.monotonic()
    run_phase = runner.run_phase

    def timed_phase(name, *args, learner=trainer.PER_MODEL, **kw):
        make = learner.make_chunk

        def make_timed(cfg, mesh):
            chunk = make(cfg, mesh)

            def call(models, params):
                start = time.monotonic()
                out = jax.block_until_ready(chunk(models, params))
                print(MARK, json.dumps({"phase": name, "start": start - t0,
                                        "end": time.monotonic() - t0}),
                      file=sys.stderr, flush=True)
                return out
            return call
        return run_phase(name, *args, learner=learner._replace(make_chunk=make_timed), **kw)

    runner.run_phase = timed_phase
    code = main(train_args)
    print(MARK, json.dumps({"exit": time.monotonic() - t0}), file=sys.stderr, flush=True)
    return code


def _timeline(stderr: str) -> dict:
    events = [json.loads(line.split(MARK, 1)[1]) for line in stderr.splitlines()
              if line.startswith(MARK)]
    chunks = [e for e in events if "phase" in e]
    exit_s = next((e["exit"] for e in events if "exit" in e), None)
    if not chunks or exit_s is None:
        raise SystemExit(f"a run failed:\n{stderr[-3000:]}")
    out = {"startup_s": round(chunks[0]["start"], 1), "phases": {}}
    for phase in dict.fromkeys(e["phase"] for e in chunks):
        mine = [e for e in chunks if e["phase"] == phase]
        rest = [e["end"] - e["start"] for e in mine[1:]]
        out["phases"][phase] = {
            "chunks": len(mine), "first_chunk_s": round(mine[0]["end"] - mine[0]["start"], 1),
            "steady_chunk_s": round(sum(rest) / len(rest), 3) if rest else None,
            "start_s": round(mine[0]["start"], 1), "end_s": round(mine[-1]["end"], 1)}
    out["finish_s"] = round(exit_s - chunks[-1]["end"], 1)
    out["exit_s"] = round(exit_s, 1)
    return out


def _start(args: list[str], devices: int, pin: str | None, log: Path) -> subprocess.Popen:
    """A worker whose stderr goes to ``log`` (a file, so no pipe fills while another process
    is being waited on)."""
    env = {**os.environ, "JAX_PLATFORMS": "cpu",
           "XLA_FLAGS": f"--xla_force_host_platform_device_count={devices}"}
    command = [sys.executable, __file__, "--worker", "--", *args, "--no-progress"]
    if pin is not None:
        command = ["taskset", "-c", pin, *command]
    with open(log, "w") as err:
        return subprocess.Popen(command, cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                                stderr=err)


def _run(procs: list[subprocess.Popen], logs: list[Path]) -> tuple[float, list[dict]]:
    start = time.monotonic()
    for p in procs:
        p.wait()
    wall = time.monotonic() - start
    errs = [log.read_text() for log in logs]
    for p, err in zip(procs, errs, strict=True):
        if p.returncode != 0:
            raise SystemExit(f"a run failed (exit {p.returncode}):\n{err[-3000:]}")
    return wall, [_timeline(err) for err in errs]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def compare(flags: list[str], scratch: Path, unpinned: bool = False) -> dict:
    logs = [scratch / f"{name}.log" for name in ("one", "two0", "two1")]
    one_wall, one = _run([_start([*flags, "--out", str(scratch / "one")], 2, None, logs[0])],
                         logs[:1])
    out = {"flags": flags, "cores": os.cpu_count(),
           "one_process_two_devices": {"wall_s": round(one_wall, 1), "process": one[0]}}
    for pinned in (True, False) if unpinned else (True,):
        name = "pinned" if pinned else "unpinned"
        coords = ["--coordinator", f"127.0.0.1:{_free_port()}", "--num-processes", "2"]
        two = [_start([*flags, "--out", str(scratch / name), *coords, "--process-id", str(k)],
                      1, str(k) if pinned else None, logs[1 + k]) for k in range(2)]
        two_wall, two_timelines = _run(two, logs[1:])
        out[f"two_{name}_processes"] = {"wall_s": round(two_wall, 1),
                                        "processes": two_timelines}
    return out


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--worker"]:
        return _worker(argv[2:] if argv[1:2] == ["--"] else argv[1:])
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("train_flags", nargs="*", help="train.py flags (after --)")
    parser.add_argument("--unpinned", action="store_true",
                        help="also run the two processes unpinned (both free to use every core)")
    args = parser.parse_args(argv)
    # Flags after CUT's: a repeated train.py flag takes its last value, so they replace or add.
    flags = [] if args.train_flags == ["--default"] else [*CUT, *args.train_flags]
    if shutil.which("taskset") is None or (os.cpu_count() or 1) < 2:
        raise SystemExit("needs Linux's taskset and at least 2 cores")
    with tempfile.TemporaryDirectory(prefix="jaxcross-cluster-wall-") as scratch:
        print(json.dumps(compare(flags, Path(scratch), args.unpinned), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
