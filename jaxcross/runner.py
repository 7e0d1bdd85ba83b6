"""Running a training phase at the edge: chunks, progress bar, metrics, atomic checkpoints.

This is the I/O side of the trainer (``jaxcross.trainer`` stays pure): it drives the jitted
chunk function, writes one JSON line of metrics per model per chunk, and checkpoints the whole
carry (weights, optimiser, replay buffers, env states, keys) as safetensors — never pickle — so
``--resume`` continues a killed run to the same result as an uninterrupted one.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from safetensors.numpy import load_file, save_file
from tqdm import tqdm

from jaxcross import trainer


def _flatten(tree) -> tuple[dict[str, np.ndarray], object]:
    leaves, treedef = jax.tree_util.tree_flatten_with_path(tree)
    flat = {}
    for path, leaf in leaves:
        name = jax.tree_util.keystr(path)
        if jnp.issubdtype(leaf.dtype, jax.dtypes.prng_key):
            leaf = jax.random.key_data(leaf)
            name += "#key"
        flat[name] = np.asarray(jax.device_get(leaf))
    return flat, treedef


def save_checkpoint(path: Path, tree, meta: dict) -> None:
    """Write ``tree`` atomically: a temp file in the same folder, fsync, then rename."""
    flat, _ = _flatten(tree)
    tmp = path.with_name(path.name + ".tmp")
    save_file(flat, str(tmp), metadata={"meta": json.dumps(meta)})
    with open(tmp, "rb") as f:
        os.fsync(f.fileno())
    os.replace(tmp, path)


def load_checkpoint(path: Path, like) -> tuple[object, dict]:
    """Read a checkpoint into the structure of ``like`` (shapes and dtypes must match)."""
    from safetensors import safe_open

    with safe_open(str(path), "np") as f:
        meta = json.loads(f.metadata()["meta"])
    flat = load_file(str(path))
    leaves, treedef = jax.tree_util.tree_flatten_with_path(like)
    out = []
    for p, leaf in leaves:
        name = jax.tree_util.keystr(p)
        if jnp.issubdtype(leaf.dtype, jax.dtypes.prng_key):
            value = jax.random.wrap_key_data(jnp.asarray(flat[name + "#key"]))
        else:
            value = jnp.asarray(flat[name])
        if value.shape != leaf.shape:
            raise ValueError(f"checkpoint {path}: {name} has shape {value.shape}, expected "
                             f"{leaf.shape} — was it written by a different configuration?")
        out.append(value)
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
    ckpt = run_dir / "checkpoints" / f"{name}.safetensors"
    ckpt.parent.mkdir(parents=True, exist_ok=True)
    metrics_path = run_dir / "metrics.jsonl"
    start = 0
    nets = jax.device_get(learner.nets(models))
    count = jax.tree.leaves(nets)[0].shape[0]
    carry = {"models": models, "best_online": nets,
             "best_score": np.full(count, -np.inf, np.float32)}
    if resume and ckpt.exists():
        carry, meta = load_checkpoint(ckpt, carry)
        start = meta["chunk"]
        _truncate_metrics(metrics_path, name, start)
    models = carry["models"]
    models = trainer.shard_models(models, mesh)
    params = trainer.shard_models(params, mesh)
    chunk_fn = learner.make_chunk(cfg, mesh)
    steps_per_chunk = cfg.chunk_iterations * cfg.envs_per_model
    last_save = time.monotonic()
    bar = tqdm(total=chunks, initial=start, desc=name, unit="chunk", disable=not progress,
               dynamic_ncols=True)
    with open(metrics_path, "a") as log:
        for c in range(start, chunks):
            models = chunk_fn(models, params)
            models, report = learner.take_stats(models)
            for i, model in enumerate(model_names):
                row = {"phase": name, "model": model, "chunk": c + 1,
                       "env_steps": (c + 1) * steps_per_chunk}
                row.update({k: _json_number(v[i]) for k, v in report.items()})
                log.write(json.dumps(row) + "\n")
            log.flush()
            bar.set_postfix(_live_metrics(report, len(model_names)))
            bar.update(1)
            if select is not None and ((c + 1) % select_every == 0 or c + 1 == chunks):
                carry = _keep_best(carry, learner.nets(models), select)
            carry["models"] = models
            if on_chunk is not None:
                on_chunk(c + 1)
            if time.monotonic() - last_save >= checkpoint_every_s or c + 1 == chunks:
                os.fsync(log.fileno())
                save_checkpoint(ckpt, carry, {"phase": name, "chunk": c + 1})
                last_save = time.monotonic()
    bar.close()
    kept = carry["best_online"] if select is not None else learner.nets(models)
    return models, kept


def _keep_best(carry: dict, online, select) -> dict:
    """Per model, keep ``online`` where it scores above the best so far."""
    score = np.asarray(select(online), np.float32)
    old_score = np.asarray(carry["best_score"])
    better = score > old_score
    pick = lambda new, old: np.where(  # noqa: E731
        better.reshape(-1, *([1] * (np.ndim(new) - 1))), np.asarray(new), np.asarray(old))
    best = jax.tree.map(pick, jax.device_get(online), carry["best_online"])
    return {**carry, "best_online": best, "best_score": np.maximum(score, old_score)}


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
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text("".join(k + "\n" for k in kept))
    os.replace(tmp, path)
