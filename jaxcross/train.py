"""Train the whole model zoo: ``python -m jaxcross.train`` (also ``jaxcross-train`` and
``python train.py``) ``[--preset paper] [--out DIR] [--quick] [--resume] [--keep-checkpoints]``.

Phase 1 trains the base shaped model (θ = 0, 0, 0) and the fixed-reward model from scratch,
together in one vmapped loop; phase 2 fine-tunes all 125 variants from the base weights (fresh
replay buffers, as the original did) in one jitted, vmapped loop. Then every model is evaluated
greedily, and the run folder gets ``zoo.safetensors`` + ``manifest.json`` (loadable with numpy
only: ``jaxcross.zoo.load``), ``metrics.jsonl``, ``evaluation.json`` and figures.

Every refusal — a bad value, an unusable ``--out``, a resume with other settings, an edited or
cut config.json or checkpoint — is one line on stderr and exit status 2, before anything is
written.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

from jaxcross.io import atomic_write
from jaxcross.learn import cluster
from jaxcross.learn.config import (
    QUICK,
    SETTINGS,
    TrainConfig,
    flag,
    load_config,
    shown,
    use_all_cores,
)


def build_parser(prog: str | None = None) -> argparse.ArgumentParser:
    """The command line of a zoo run: the run's own flags, then one flag per TrainConfig field
    (its docstring and default as the help; the flag's value is None unless given)."""
    parser = argparse.ArgumentParser(prog=prog, description=TRAIN_DESCRIPTION)
    parser.add_argument("--out", type=Path,
                        help="run folder, new or empty (default: a new one under runs/)")
    parser.add_argument("--quick", action="store_true",
                        help="smoke-run budget (a few minutes): sets the fields marked --quick")
    parser.add_argument("--resume", action="store_true",
                        help="continue the run in --out from its checkpoints, with its saved "
                             "settings (flags that differ from them are refused)")
    parser.add_argument("--keep-checkpoints", action="store_true",
                        help="keep checkpoints/ after the run succeeds (default: removed; "
                             "they hold the replay buffers)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    group = parser.add_argument_group(
        "several processes (jax.distributed)",
        "Train as one of N cooperating processes (one per host, or several on one host) that "
        "shard the model axis over all their devices; process 0 writes the run folder. "
        "JAX_COORDINATOR_ADDRESS stands in for --coordinator.")
    group.add_argument("--coordinator", metavar="HOST:PORT",
                       help="the coordinator's address (process 0 serves it)")
    group.add_argument("--num-processes", type=int, metavar="N", help="processes in the run")
    group.add_argument("--process-id", type=int, metavar="K", help="this process, 0..N-1")
    group.add_argument("--cluster", metavar="METHOD",
                       help=f"detect the coordinates not given from the cluster: "
                            f"{', '.join(cluster.CLUSTER_METHODS)} (e.g. slurm under srun)")
    group.add_argument("--cluster-timeout", type=float, default=cluster.DEFAULT_TIMEOUT_S,
                       metavar="SECONDS",
                       help="give up when the cluster has not formed by then (default: "
                            "%(default)g)")
    for path, setting in SETTINGS.items():
        default = f"default: {shown(setting.default)}"
        if path in QUICK:
            default += f"; --quick: {shown(QUICK[path])}"
        phase = _PHASE_LABELS.get(path.partition(".")[0] if "." in path else "", "")
        help_text = f"{phase}{setting.doc} ({default})".strip().replace("%", "%%")
        if setting.type == "bool":
            parser.add_argument(flag(path), dest=path, type=_parse_bool, default=None,
                                metavar="BOOL", help=help_text)
        elif setting.type == "tuple[int, ...]":
            parser.add_argument(flag(path), dest=path, type=int, nargs="+", default=None,
                                metavar="WIDTH", help=help_text)
        else:
            kind = {"int": int, "float": float, "str": str}[setting.type]
            parser.add_argument(flag(path), dest=path, type=kind, default=None,
                                metavar=flag(path)[2:].replace("-", "_").upper(), help=help_text)
    return parser


_PHASE_LABELS = {"base": "Phase 1: ", "finetune": "Phase 2: "}
TRAIN_DESCRIPTION = ("Train the whole model zoo (phase 1: base and fixed-reward models; phase 2: "
                     "the 125 variants), evaluate it and export it to the run folder.")


def _parse_bool(text: str) -> bool:
    if text.lower() in ("1", "true", "yes", "on"):
        return True
    if text.lower() in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def _given(args: argparse.Namespace) -> dict:
    """The settings given on the command line, by dotted path."""
    given = {p: getattr(args, p) for p in SETTINGS if getattr(args, p) is not None}
    return {p: tuple(v) if isinstance(v, list) else v for p, v in given.items()}


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    given = _given(args)
    return TrainConfig.quick(given) if args.quick else TrainConfig().replaced(given)


def resume_conflicts(args: argparse.Namespace, saved: TrainConfig) -> list[str]:
    """The settings the command line asks for that differ from the run's saved ones, each as
    ``--lr 0.1 (run: 0.0005)``; ``--quick`` asks for its whole budget (QUICK)."""
    given = _given(args)
    asked = {**(QUICK if args.quick else {}), **given}
    conflicts = []
    for path, value in asked.items():
        if value != saved.value(path):
            origin = flag(path) if path in given else f"--quick's {flag(path)}"
            conflicts.append(f"{origin} {shown(value)} (run: {shown(saved.value(path))})")
    return conflicts


class Refused(Exception):
    """A run that must not start; the message is the one line the user sees."""


def main(argv: list[str] | None = None) -> int:
    use_all_cores()  # before JAX starts its backend
    args = build_parser().parse_args(argv)
    try:
        coords = cluster.coordinates(args.coordinator, args.num_processes, args.process_id,
                                     args.cluster, args.cluster_timeout)
        if coords is not None:
            cluster.join(coords)  # before any other JAX call
        run_dir, cfg = prepare(args) if coords is None else prepare_on_process_0(args)
    except (cluster.ClusterError, Refused) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2

    import jax

    from jaxcross.learn.pipeline import train_zoo
    from jaxcross.learn.runner import CheckpointError, is_writer, prune_checkpoints
    from jaxcross.view.plots import plot_run

    started = time.monotonic()
    try:
        if coords is not None:
            cluster.share_compilations()
        summary = train_zoo(cfg, run_dir, resume=args.resume, progress=not args.no_progress,
                            figures=plot_run)
    except CheckpointError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except Exception as err:  # noqa: BLE001 — with several processes, any failure ends the run
        if coords is None:
            raise
        cluster.exit_lost_peer(err, jax.process_index(), run_dir)
    if not is_writer():
        print(f"process {coords.process_id}: done in {time.monotonic() - started:.0f} s")
        return 0
    print(f"zoo written to {run_dir} in {time.monotonic() - started:.0f} s")
    if not args.keep_checkpoints:
        freed = prune_checkpoints(run_dir)
        if freed:
            print(f"checkpoints removed ({freed / 2**20:.0f} MiB; --keep-checkpoints keeps them)")
    for line in summary:
        print(line)
    return 0


def prepare_on_process_0(args) -> tuple[Path, TrainConfig]:
    """``prepare`` in a multi-process run: process 0 checks and writes the run folder (or
    reads the saved configuration, with --resume) and sends every process its folder and
    configuration, so all train the same run whatever their other flags; a refusal on process
    0 stops them all. The folder must be on a filesystem they share: each process writes its
    own shards of the checkpoints there, and process 0 everything else."""
    import jax
    import numpy as np
    from jax.experimental import multihost_utils

    message, refusal = b"", None
    if jax.process_index() == 0:
        try:
            run_dir, cfg = prepare(args)
            message = json.dumps({"run_dir": str(run_dir.absolute()),
                                  "config": dataclasses.asdict(cfg)}).encode()
        except Refused as err:
            refusal = err
    size = int(multihost_utils.broadcast_one_to_all(np.int32(len(message))))
    if size == 0:
        raise refusal or Refused("process 0 refused the run (its error says why)")
    padded = np.frombuffer(message.ljust(size, b" "), np.uint8)
    received = json.loads(bytes(multihost_utils.broadcast_one_to_all(padded)))
    if jax.process_index() == 0:
        return run_dir, cfg
    config = received["config"]
    return Path(received["run_dir"]), TrainConfig.from_dict(config)


def prepare(args) -> tuple[Path, TrainConfig]:
    """Check everything about the run before anything is written, then write its config.json
    (a new run only); returns the run folder and the configuration to train. Refused says why
    not."""
    try:
        cfg = config_from_args(args)
    except ValueError as err:
        raise Refused(err) from None
    if args.resume and args.out is None:
        raise Refused("--resume needs --out RUN_DIR (the run to continue)")
    run_dir = args.out or Path("runs") / datetime.now(UTC).strftime("%Y%m%d-%H%M%S")
    if run_dir.exists() and not run_dir.is_dir():
        raise Refused(f"--out {run_dir} is a file, not a folder")
    saved = run_dir / "config.json"
    if args.resume:
        return run_dir, _resumable(args, run_dir)
    if saved.exists() or (run_dir / "manifest.json").exists():
        raise Refused(f"{run_dir} already holds a run; use --resume or another --out")
    if run_dir.is_dir() and any(run_dir.iterdir()):
        raise Refused(f"--out {run_dir} is not empty; choose a new or empty folder")
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        atomic_write(saved, json.dumps(dataclasses.asdict(cfg), indent=1).encode())
    except OSError as err:
        raise Refused(f"cannot write the run folder {run_dir}: {err.strerror or err}") from None
    return run_dir, cfg


def _resumable(args, run_dir: Path) -> TrainConfig:
    """The saved configuration of the run to continue, if the command line asks for nothing
    else and there is something left to do."""
    saved = run_dir / "config.json"
    if not saved.exists():
        raise Refused(f"{run_dir} holds no run to resume (no config.json)")
    try:
        cfg = load_config(saved)
    except ValueError as err:
        raise Refused(err) from None
    conflicts = resume_conflicts(args, cfg)
    if conflicts:
        raise Refused(f"{run_dir} was started with other settings, and --resume continues "
                      f"with the saved ones: {'; '.join(conflicts)}. Drop these flags, or "
                      f"train into another --out")
    from jaxcross.learn.runner import checkpoint_files  # imports JAX: after the quick refusals

    if (run_dir / "manifest.json").exists() and not checkpoint_files(run_dir):
        raise Refused(f"{run_dir} is a finished run (its checkpoints were removed when it "
                      f"succeeded); nothing to resume")
    return cfg


if __name__ == "__main__":
    sys.exit(main())
