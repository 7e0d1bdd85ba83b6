"""Running a training phase at the edge: chunks, progress bar, metrics, atomic checkpoints.

This is the I/O side of the trainer (``jaxcross.learn.trainer`` stays pure): it drives the jitted
chunk function, writes one JSON line of metrics per model per chunk, and checkpoints the whole
carry (weights, optimiser, replay buffers, env states, keys) as safetensors — never pickle — so
``--resume`` continues a killed run to the same result as an uninterrupted one.
"""

from __future__ import annotations

import contextlib
import json
import os
import time
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from safetensors import SafetensorError, safe_open
from safetensors.numpy import load_file, save_file
from tqdm import tqdm

from jaxcross.io import atomic_write
from jaxcross.learn import trainer

CHECKPOINTS = "checkpoints"  # the run folder's subfolder of phase checkpoints


def _flatten(tree) -> tuple[dict[str, np.ndarray], object]:
    leaves, treedef = jax.tree_util.tree_flatten_with_path(tree)
    names, data = [], []
    for path, leaf in leaves:
        name = jax.tree_util.keystr(path)
        if jnp.issubdtype(leaf.dtype, jax.dtypes.prng_key):
            leaf = jax.random.key_data(leaf)
            name += "#key"
        names.append(name)
        data.append(leaf)
    flat = {name: np.asarray(x) for name, x in zip(names, trainer.gather(data), strict=True)}
    return flat, treedef


def is_writer() -> bool:
    """Whether this process writes the run folder: the only one, or process 0 of several."""
    return jax.process_index() == 0


def save_checkpoint(path: Path, tree, meta: dict) -> None:
    """Write ``tree`` atomically: a temp file in the same folder, fsync, then rename. With
    several processes every one gathers (a collective) and process 0 writes."""
    flat, _ = _flatten(tree)
    if not is_writer():
        return
    tmp = path.with_name(path.name + ".tmp")
    save_file(flat, str(tmp), metadata={"meta": json.dumps(meta)})
    with open(tmp, "rb") as f:
        os.fsync(f.fileno())
    os.replace(tmp, path)


class CheckpointError(ValueError):
    """A checkpoint this run cannot continue from: unreadable, cut short, edited, or written
    by another configuration. The message is one line and names the file."""


def load_checkpoint(path: Path, like) -> tuple[object, dict]:
    """Read a checkpoint into the structure of ``like`` (names, shapes and dtypes must match);
    CheckpointError otherwise."""
    redo = "delete it to redo that phase, or train into another --out"
    try:
        with safe_open(str(path), "np") as f:
            meta = json.loads((f.metadata() or {})["meta"])
        flat = load_file(str(path))
    except (OSError, SafetensorError, KeyError, ValueError) as err:
        raise CheckpointError(f"checkpoint {path} is unreadable ({err}); {redo}") from None
    leaves, treedef = jax.tree_util.tree_flatten_with_path(like)
    out = []
    for p, leaf in leaves:
        name = jax.tree_util.keystr(p)
        is_key = jnp.issubdtype(leaf.dtype, jax.dtypes.prng_key)
        stored = flat.get(name + "#key" if is_key else name)
        want = jax.random.key_data(leaf) if is_key else leaf
        if stored is None or stored.shape != want.shape or stored.dtype != want.dtype:
            found = "nothing" if stored is None else f"{stored.dtype}{list(stored.shape)}"
            raise CheckpointError(f"checkpoint {path} holds {found} for {name}, expected "
                                  f"{want.dtype}{list(want.shape)}: written by another "
                                  f"configuration or edited; {redo}")
        value = jnp.asarray(stored)
        out.append(jax.random.wrap_key_data(value) if is_key else value)
    return jax.tree_util.tree_unflatten(treedef, out), meta


def run_phase(
    name: str,
    models,
    params,
    cfg: trainer.LearnerConfig,
    *,
    model_names: list[str],
    run_dir: Path,
    checkpoint_every_s: float,
    resume: bool,
    progress: bool = True,
    on_chunk: Callable[[int], None] | None = None,
    select: Callable[[object], np.ndarray] | None = None,
    selections: int = 8,
    learner: trainer.Learner = trainer.PER_MODEL,
):
    """Train stacked ``models`` for ``cfg.iterations``; returns the trained models and, per
    model, the weights to keep.

    Metrics rows go to ``run_dir/metrics.jsonl``; the checkpoint to
    ``run_dir/checkpoints/{name}.safetensors``. With ``resume`` the phase restarts from its
    checkpoint (and rows written after it are dropped, so the log has no duplicates).

    With ``select`` (stacked online weights → one score per model, higher is better), the
    weights are scored ``selections`` times, evenly spaced (the last at the end), and each model
    keeps its best-scoring snapshot: DQN's greedy quality wanders from update to update, and
    this is the usual best-model selection on held-out episodes. The starting weights are not
    candidates, so a fine-tuned variant is always a fine-tuned model, never a copy of its
    start. Without ``select`` the final weights are kept.
    """
    mesh = trainer.model_mesh()
    chunks = max(1, cfg.iterations // cfg.chunk_iterations)
    select_every = max(1, chunks // max(1, selections))
    ckpt = run_dir / CHECKPOINTS / f"{name}.safetensors"
    writer = is_writer()
    if writer:
        ckpt.parent.mkdir(parents=True, exist_ok=True)
    metrics_path = run_dir / "metrics.jsonl"
    start = 0
    nets = jax.device_get(learner.nets(models))
    count = jax.tree.leaves(nets)[0].shape[0]
    carry = {"models": models, "best_online": nets,
             "best_score": np.full(count, -np.inf, np.float32)}
    if resume and ckpt.exists():
        carry, meta = load_checkpoint(ckpt, carry)
        start = meta.get("chunk") if meta.get("phase") == name else None
        if not (isinstance(start, int) and 0 < start <= chunks):
            raise CheckpointError(f"checkpoint {ckpt} says {meta}, not a chunk 1..{chunks} of "
                                  f"phase {name!r}: edited or from another configuration")
    if resume:  # with or without a checkpoint: rows a killed run logged after it go
        _truncate_metrics(metrics_path, name, start)
    models = carry["models"]
    models = trainer.shard_models(models, mesh)
    params = trainer.shard_models(params, mesh)
    chunk_fn = learner.make_chunk(cfg, mesh)
    steps_per_chunk = cfg.chunk_iterations * cfg.envs_per_model
    last_save = time.monotonic()
    bar = tqdm(total=chunks, initial=start, desc=name, unit="chunk",
               disable=not (progress and writer), dynamic_ncols=True)
    with open(metrics_path, "a") if writer else contextlib.nullcontext() as log:
        for c in range(start, chunks):
            models = chunk_fn(models, params)
            models, report = learner.take_stats(models)
            if log is not None:
                for i, model in enumerate(model_names):
                    row = {"phase": name, "model": model, "chunk": c + 1,
                           "env_steps": (c + 1) * steps_per_chunk}
                    row.update({k: _json_number(v[i]) for k, v in report.items()})
                    log.write(json.dumps(row) + "\n")
                log.flush()
            elif progress:
                print(f"process {jax.process_index()}: {name} chunk {c + 1}/{chunks}",
                      flush=True)
            bar.set_postfix(_live_metrics(report, len(model_names)))
            bar.update(1)
            if select is not None and ((c + 1) % select_every == 0 or c + 1 == chunks):
                carry = _keep_best(carry, learner.nets(models), select)
            carry["models"] = models
            if on_chunk is not None:
                on_chunk(c + 1)
            if _agreed(time.monotonic() - last_save >= checkpoint_every_s or c + 1 == chunks):
                if log is not None:
                    os.fsync(log.fileno())
                save_checkpoint(ckpt, carry, {"phase": name, "chunk": c + 1})
                last_save = time.monotonic()
    bar.close()
    kept = carry["best_online"] if select is not None else trainer.gather(learner.nets(models))
    return models, kept


def _keep_best(carry: dict, online, select) -> dict:
    """Per model, keep ``online`` where it scores above the best so far."""
    score = np.asarray(select(online), np.float32)
    old_score = np.asarray(carry["best_score"])
    better = score > old_score
    pick = lambda new, old: np.where(  # noqa: E731
        better.reshape(-1, *([1] * (np.ndim(new) - 1))), np.asarray(new), np.asarray(old))
    best = jax.tree.map(pick, trainer.gather(online), carry["best_online"])
    return {**carry, "best_online": best, "best_score": np.maximum(score, old_score)}


def _agreed(due: bool) -> bool:
    """Process 0's answer on every process (a checkpoint is a collective, so all must take
    the same branch although their clocks differ); the answer itself with one process."""
    if jax.process_count() == 1:
        return due
    from jax.experimental import multihost_utils

    return bool(multihost_utils.broadcast_one_to_all(np.int32(due)))


def _live_metrics(report: dict, n: int) -> dict[str, str]:
    """Means over the real (unpadded) models of this chunk's finished training episodes."""
    live = {}
    for key, short, fmt in (("goal_rate", "goal", ".2f"), ("collision_rate", "collide", ".3f"),
                            ("mean_return", "ret", ".0f")):
        values = report[key][:n]
        finite = values[np.isfinite(values)]
        live[short] = format(float(finite.mean()), fmt) if finite.size else "-"
    return live


def _json_number(x):
    x = float(x)
    return None if not np.isfinite(x) else x


def _truncate_metrics(path: Path, phase: str, chunk: int) -> None:
    """Drop the rows of ``phase`` logged after ``chunk`` (they will be produced again)."""
    if not path.exists():
        return
    kept = []
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue  # a line cut by the crash
        if row.get("phase") != phase or row.get("chunk", 0) <= chunk:
            kept.append(line)
    atomic_write(path, "".join(k + "\n" for k in kept).encode())


def checkpoint_files(run_dir: Path) -> list[Path]:
    """The phase checkpoints of a run folder (and temp files a kill left mid-write)."""
    folder = run_dir / CHECKPOINTS
    return sorted(folder.glob("*.safetensors")) + sorted(folder.glob("*.safetensors.tmp"))


def prune_checkpoints(run_dir: Path) -> int:
    """Delete a finished run's checkpoints (they hold every replay buffer and are only needed
    to resume); returns the bytes freed. The folder goes too once it is empty."""
    freed = 0
    for path in checkpoint_files(run_dir):
        freed += path.stat().st_size
        path.unlink()
    folder = run_dir / CHECKPOINTS
    if folder.is_dir() and not any(folder.iterdir()):
        folder.rmdir()
    return freed


class Stages:
    """A progress bar over the steps after training that have no chunks to count (evaluation,
    suite, export, figures): which step runs, how many are done, the time so far."""

    def __init__(self, total: int, progress: bool = True, desc: str = "finish"):
        self._bar = tqdm(total=total, desc=desc, unit="step", disable=not progress,
                         dynamic_ncols=True,
                         bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}]")
        self._desc = desc
        self._running = False

    def step(self, name: str) -> None:
        """``name`` starts now (the step before it, if any, is done)."""
        if self._running:
            self._bar.update(1)
        self._running = True
        self._bar.set_description_str(f"{self._desc}: {name}")

    def close(self) -> None:
        """The last step is done."""
        if self._running:
            self._bar.update(1)
        self._running = False
        self._bar.close()
