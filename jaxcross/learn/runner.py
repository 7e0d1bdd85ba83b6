"""Running a training phase at the edge: chunks, progress bar, metrics, atomic checkpoints.

This is the I/O side of the trainer (``jaxcross.learn.trainer`` stays pure): it drives the jitted
chunk function, writes one JSON line of metrics per model per chunk, and checkpoints the whole
carry (weights, optimiser, replay buffers, env states, keys) with orbax-checkpoint — arrays in
tensorstore files, never pickle; each process writes its own shards — so ``--resume`` continues
a killed run, on one process or several, to the same result as an uninterrupted one.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np
import orbax.checkpoint as ocp
from tqdm import tqdm

from jaxcross.io import atomic_write
from jaxcross.learn import sharding, trainer

CHECKPOINTS = "checkpoints"  # the run folder's subfolder of phase checkpoints
SELECTIONS = "selections.jsonl"  # the run folder's log of every best-weights selection


class Selection(NamedTuple):
    """What a selector says of stacked weights, per model: a score (higher is better), whether
    the snapshot is within the safety gates, and metrics logged beside them in ``SELECTIONS``."""

    score: np.ndarray  # float[M]
    safe: np.ndarray  # bool[M]
    metrics: dict[str, np.ndarray]  # name → float[M]


class RunnersUp(NamedTuple):
    """The snapshots each net ranked second, third, ... in its best-weights selections
    (``run_phase``'s ``shortlist``): weights with leading axes [ranks, nets], and whether each
    is a trained snapshot (False: a slot no trained snapshot filled, or the starting
    weights)."""

    online: object
    trained: np.ndarray  # bool[ranks, nets]


UNSAFE_START, UNSAFE, SAFE_START, SAFE_TRAINED = 0, 1, 2, 3
"""Tiers of a candidate snapshot, compared before scores: any safe trained snapshot beats the
safe starting weights, which beat every unsafe trained snapshot; unsafe starting weights come
last (an unsafe start is no fallback)."""


def is_writer() -> bool:
    """Whether this process writes the run folder: the only one, or process 0 of several."""
    return jax.process_index() == 0


class CheckpointError(ValueError):
    """A checkpoint this run cannot continue from: unreadable, cut short, edited, or written
    by another configuration. The message is one line and names the folder."""


def _named_leaves(tree) -> tuple[dict[str, tuple[str, object]], object]:
    """``{storage name: (readable name, leaf)}`` and the tree's structure. PRNG keys are stored
    as their raw uint32 data; storage names keep to letters, digits and ``_``."""
    leaves, treedef = jax.tree_util.tree_flatten_with_path(tree)
    named = {}
    for path, leaf in leaves:
        name, key = jax.tree_util.keystr(path), sharding.is_key(leaf)
        stored = re.sub(r"[^A-Za-z0-9]+", "_", name).strip("_") + ("_key" if key else "")
        named[stored] = (name, jax.random.key_data(leaf) if key else leaf)
    if len(named) != len(leaves):
        raise ValueError("two leaves of the checkpointed tree share a storage name")
    return named, treedef


class PhaseCheckpoints:
    """One phase's checkpoints in ``folder`` (orbax-checkpoint): a step per chunk, the latest
    kept. Every process writes its own shards of the sharded model axis; orbax writes into a
    temporary folder and renames it once every process is done, so a kill mid-write leaves the
    previous checkpoint whole. With several processes ``folder`` must be on a filesystem they
    all share, and every method is a collective: all processes call it at the same point."""

    def __init__(self, folder: Path):
        options = ocp.CheckpointManagerOptions(max_to_keep=1, create=True,
                                               cleanup_tmp_directories=True,
                                               enable_async_checkpointing=False)
        self.folder = folder
        self._manager = ocp.CheckpointManager(folder.absolute(), options=options,
                                              item_handlers=ocp.StandardCheckpointHandler())

    def latest(self) -> int | None:
        """The chunk of the newest complete checkpoint, None when there is none."""
        return self._manager.latest_step()

    def save(self, chunk: int, tree) -> None:
        named, _ = _named_leaves(tree)
        self._manager.save(chunk, args=ocp.args.StandardSave(
            {k: leaf for k, (_, leaf) in named.items()}))

    def restore(self, chunk: int, like):
        """The checkpoint of ``chunk`` in the structure, shapes, dtypes and shardings of
        ``like``; CheckpointError when they differ or the files are damaged."""
        redo = "delete it to redo that phase, or train into another --out"
        named, treedef = _named_leaves(like)
        try:
            stored = dict(self._manager.item_metadata(chunk).tree)
        except Exception as err:  # orbax and tensorstore raise many kinds for a damaged folder
            raise CheckpointError(f"checkpoint {self.folder} is unreadable "
                                  f"({type(err).__name__}); {redo}") from None
        for key, (name, want) in named.items():
            got = stored.get(key)
            if got is None or tuple(got.shape) != want.shape or got.dtype != want.dtype:
                found = "nothing" if got is None else f"{got.dtype}{list(got.shape)}"
                raise CheckpointError(f"checkpoint {self.folder} holds {found} for {name}, "
                                      f"expected {want.dtype}{list(want.shape)}: written by "
                                      f"another configuration or edited; {redo}")
        target = {k: ocp.utils.to_shape_dtype_struct(leaf) for k, (_, leaf) in named.items()}
        try:
            flat = self._manager.restore(chunk, args=ocp.args.StandardRestore(target))
        except Exception as err:  # a shard file cut or edited after its metadata was written
            raise CheckpointError(f"checkpoint {self.folder} is unreadable "
                                  f"({type(err).__name__}); {redo}") from None
        leaves = [jax.random.wrap_key_data(flat[k]) if sharding.is_key(leaf) else flat[k]
                  for k, leaf in zip(named, jax.tree.leaves(like), strict=True)]
        return jax.tree_util.tree_unflatten(treedef, leaves)

    def close(self) -> None:
        self._manager.close()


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
    select: Callable[[object], Selection] | None = None,
    selections: int = 8,
    start_is_fallback: bool | Sequence[bool] = False,
    learner: trainer.Learner = trainer.PER_MODEL,
    net_names: Sequence[str | None] | None = None,
    shortlist: int = 1,
):
    """Train stacked ``models`` for ``cfg.iterations``; returns the trained models, per model
    the weights to keep, and the runners-up (``RunnersUp``: with ``select`` and a
    ``shortlist`` above 1, the ``shortlist - 1`` snapshots ranked after the kept one; else
    None).

    Metrics rows go to ``run_dir/metrics.jsonl``; the checkpoints to
    ``run_dir/checkpoints/{name}/`` (``PhaseCheckpoints``). With ``resume`` the phase restarts
    from its latest checkpoint (and rows written after it are dropped, so the log has no
    duplicates).

    With ``select`` (stacked online weights → a ``Selection``), the weights are scored
    ``selections`` times, evenly spaced (the last at the end), and each model keeps its best
    snapshot, safe ones first, then by score: DQN's greedy quality wanders from update to update,
    and this is the usual best-model selection on held-out episodes. With ``start_is_fallback``
    the starting weights are scored too, as a fallback only: they are kept where no trained
    snapshot is safe and they are, so a fine-tuned model is a copy of its start only where
    fine-tuning never gave a safe one and the start is safe (``start_is_fallback`` per model:
    only those). Every selection is logged, one row per model, to
    ``run_dir/selections.jsonl``, named ``net_names`` where the nets ``learner.nets`` gives
    are not the models (None: a padding net, not logged; default ``model_names``). Without
    ``select`` the final weights are kept.
    """
    mesh = sharding.model_mesh()
    chunks = max(1, cfg.iterations // cfg.chunk_iterations)
    select_every = max(1, chunks // max(1, selections))
    writer = is_writer()
    metrics_path, selections_path = run_dir / "metrics.jsonl", run_dir / SELECTIONS
    start = 0
    nets = sharding.gather(learner.nets(models))
    count = jax.tree.leaves(nets)[0].shape[0]
    carry = {"models": sharding.shard_models(models, mesh), "best_online": nets,
             "best_score": np.full(count, -np.inf, np.float32),
             "best_tier": np.full(count, UNSAFE_START, np.int32)}
    if shortlist > 1 and select is not None:
        ranks = shortlist - 1
        carry |= {"runner_online": jax.tree.map(
                      lambda x: np.broadcast_to(x, (ranks, *x.shape)).copy(), nets),
                  "runner_score": np.full((ranks, count), -np.inf, np.float32),
                  "runner_tier": np.full((ranks, count), UNSAFE_START, np.int32)}
    ckpt = PhaseCheckpoints(run_dir / CHECKPOINTS / name)
    latest = ckpt.latest() if resume else None
    if latest is not None:
        start = latest
        if not 0 < start <= chunks:
            raise CheckpointError(f"checkpoint {ckpt.folder} is of chunk {start}, not of "
                                  f"1..{chunks}: edited or from another configuration")
        carry = ckpt.restore(start, carry)
    if resume and writer:  # with or without a checkpoint: rows a killed run logged after it go
        _truncate_metrics(metrics_path, name, start)
        # without a checkpoint, the starting weights' selection (chunk 0) is made again
        _truncate_metrics(selections_path, name, start if latest is not None else -1)
    models = carry["models"]

    def keep_best(carry, models, chunk: int, trained: bool) -> dict:
        carry, rows = _keep_best(carry, learner.nets(models), select, trained, fallback)
        if writer:
            with open(selections_path, "a") as log:
                log.writelines(json.dumps({"phase": name, "model": model, "chunk": chunk,
                                           **{k: _json_value(v[i]) for k, v in rows.items()}})
                               + "\n" for i, model in enumerate(net_names or model_names)
                               if model is not None)
        return carry

    fallback = np.broadcast_to(np.asarray(start_is_fallback, bool), (count,))
    if select is not None and fallback.any() and latest is None:
        carry = keep_best(carry, models, 0, trained=False)
    params = sharding.shard_models(params, mesh)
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
                carry = keep_best(carry, models, c + 1, trained=True)
            carry["models"] = models
            if on_chunk is not None:
                on_chunk(c + 1)
            if _agreed(time.monotonic() - last_save >= checkpoint_every_s or c + 1 == chunks):
                if log is not None:
                    os.fsync(log.fileno())
                ckpt.save(c + 1, carry)
                last_save = time.monotonic()
    bar.close()
    ckpt.close()
    if select is None:
        return models, sharding.gather(learner.nets(models)), None
    runners = None
    if "runner_online" in carry:
        tier = np.asarray(carry["runner_tier"])
        runners = RunnersUp(carry["runner_online"], (tier == UNSAFE) | (tier == SAFE_TRAINED))
    return models, carry["best_online"], runners


def _keep_best(carry: dict, online, select, trained: bool,
               fallback: np.ndarray) -> tuple[dict, dict]:
    """Per model, keep ``online`` where it beats the best so far (a higher tier, or the same
    tier and a higher score), and, with runners-up in the carry, rank it among them the same
    way (an earlier snapshot wins a tie); the carry and the selection's per-model rows (its
    metrics, score, safe, and whether it was kept as the best). Starting weights (not
    ``trained``) are a safe fallback only for the models of ``fallback``."""
    chosen = select(online)
    score = np.asarray(chosen.score, np.float32)
    if trained:
        tier = np.where(chosen.safe, SAFE_TRAINED, UNSAFE)
    else:
        tier = np.where(chosen.safe & fallback, SAFE_START, UNSAFE_START)
    tier = tier.astype(np.int32)
    runners = "runner_online" in carry

    def candidates(best, new, runner=None):  # [best, runners..., new]: [ranks + 1, nets, ...]
        return np.concatenate([np.asarray(best)[None],
                               *([np.asarray(runner)] if runner is not None else []),
                               np.asarray(new)[None]])

    scores = candidates(carry["best_score"], score, carry.get("runner_score"))
    tiers = candidates(carry["best_tier"], tier, carry.get("runner_tier"))
    entry = np.broadcast_to(np.arange(len(scores))[:, None], scores.shape)
    order = np.lexsort((entry, -scores, -tiers), axis=0)[:-1]  # the ranks kept, best first

    def ranked(x):
        return np.take_along_axis(x, order.reshape(*order.shape, *[1] * (x.ndim - 2)), axis=0)

    weights = jax.tree.map(lambda *xs: ranked(candidates(*xs)), carry["best_online"],
                           sharding.gather(online), *([carry["runner_online"]] if runners else []))
    scores, tiers = ranked(scores), ranked(tiers)
    better = order[0] == len(order)  # the new snapshot (the last candidate) ranks first
    rows = {**chosen.metrics, "score": score, "safe": np.asarray(chosen.safe), "kept": better}
    out = {**carry, "best_online": jax.tree.map(lambda x: x[0], weights),
           "best_score": scores[0], "best_tier": tiers[0]}
    if runners:
        out |= {"runner_online": jax.tree.map(lambda x: x[1:], weights),
                "runner_score": scores[1:], "runner_tier": tiers[1:]}
    return out, rows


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


def _json_value(x):
    """A logged per-model value: booleans as such, numbers as ``_json_number``."""
    return bool(x) if isinstance(x, (bool, np.bool_)) else _json_number(x)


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
    """The phase checkpoint folders of a run folder."""
    folder = run_dir / CHECKPOINTS
    return sorted(p for p in folder.iterdir() if p.is_dir()) if folder.is_dir() else []


def prune_checkpoints(run_dir: Path) -> int:
    """Delete a finished run's checkpoints (they hold every replay buffer and are only needed
    to resume); returns the bytes freed. The folder goes too once it is empty."""
    freed = 0
    for phase in checkpoint_files(run_dir):
        freed += sum(f.stat().st_size for f in phase.rglob("*") if f.is_file())
        shutil.rmtree(phase)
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
