"""Replay sampling: uniform n-step rows of the ring buffer, and failure replay (the steps that
led to recent collisions, kept after the ring has overwritten them, and a share of every batch
drawn from them).

Late in training a model collides in about one episode of a hundred, so the replay ring (the
last 8,192 iterations at the defaults) holds a handful of collisions at any time, a fraction of
a percent of its transitions, and the steps that led to each leave it after a few thousand
iterations. The greedy policy's rare failures are then what its Q-network fits least. Each
collision's last ``failure_window`` steps are copied, when it happens, into a ring of
``failure_segments`` segments (one segment per collision, its steps in order), and
``failure_share`` of every batch is n-step transitions drawn from those segments: every target
is still the environment's own return (off-policy data, not a changed reward), only where the
network spends its fit moves.

At most one collision an iteration is kept (the lowest env id among those that collided):
copying a fixed-size segment keeps the step jit- and vmap-friendly, and two envs of one model
colliding in the same step is rare once a model drives well.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxcross.learn.config import LearnerConfig


class NStepRows(NamedTuple):
    """Where a batch of n-step transitions lies in a ring buffer."""

    first: jax.Array  # int32[B] the transition whose (obs, action) is learned
    index: jax.Array  # int32[n, B] its k-th step (repeating the last live one after an end)
    alive: jax.Array  # bool[n, B] whether step k is still inside the episode
    discounts: jax.Array  # float32[n, B] γ^k for each step
    last: jax.Array  # int32[B] the last live step: its next_obs is bootstrapped from
    discount: jax.Array  # float32[B] γ^(live steps): the bootstrap's discount


def nstep_rows(key: jax.Array, done: jax.Array, iteration, cfg: LearnerConfig) -> NStepRows:
    """Uniform n-step rows. The ring holds rows of ``envs_per_model`` transitions, one row per
    iteration, so env j's consecutive steps are consecutive rows; an n-step return stops at the
    first ``done`` step."""
    e, rows = cfg.envs_per_model, cfg.buffer_size // cfg.envs_per_model
    written = jnp.minimum(iteration + 1, rows)
    oldest = jnp.where(iteration + 1 > rows, (iteration + 1) % rows, 0)
    k_row, k_env = jax.random.split(key)
    starts = jax.random.randint(k_row, (cfg.batch_size,), 0,
                                jnp.maximum(written - cfg.n_step + 1, 1))
    env = jax.random.randint(k_env, (cfg.batch_size,), 0, e)
    return nstep_walk(lambda k: ((oldest + starts + k) % rows) * e + env, done, cfg)


def nstep_walk(step_index: Callable, done: jax.Array, cfg: LearnerConfig) -> NStepRows:
    """The n-step rows whose k-th step is at ``step_index(k)`` (int32[B]) of a buffer with
    ``done`` flags: each return stops at its first ``done`` step."""
    first = step_index(0)
    alive = jnp.ones(first.shape, bool)
    discount = jnp.ones(first.shape, jnp.float32)
    last = first
    index, alives, discounts = [], [], []
    for k in range(cfg.n_step):
        idx = step_index(k)
        index.append(idx)
        alives.append(alive)
        discounts.append(discount)
        discount = jnp.where(alive, discount * cfg.gamma, discount)
        last = jnp.where(alive, idx, last)
        alive = alive & ~done[idx]
    return NStepRows(first, jnp.stack(index), jnp.stack(alives), jnp.stack(discounts), last,
                     discount)


class Failures(NamedTuple):
    """The steps before recent collisions of one model (or group)."""

    steps: NamedTuple  # the replay buffer's type, each leaf [segments, window, ...]
    length: jax.Array  # int32[segments] steps of the segment inside its episode (0: unwritten)
    count: jax.Array  # int32[] segments written so far


def failure_rows_per_batch(cfg: LearnerConfig) -> int:
    """How many of a batch's transitions come from the failure segments."""
    return int(round(cfg.failure_share * cfg.batch_size))


def init_failures(buffer: NamedTuple, cfg: LearnerConfig) -> Failures:
    """Empty segments shaped like ``buffer``'s rows (one, never written, when failure replay is
    off: checkpoints cannot hold arrays of size zero)."""
    segments = cfg.failure_segments if failure_rows_per_batch(cfg) else 1
    steps = jax.tree.map(
        lambda x: jnp.zeros((segments, cfg.failure_window, *x.shape[1:]), x.dtype), buffer)
    return Failures(steps, jnp.zeros(segments, jnp.int32), jnp.zeros((), jnp.int32))


def record(failures: Failures, buffer: NamedTuple, iteration, collided: jax.Array,
           time: jax.Array, cfg: LearnerConfig) -> Failures:
    """``failures`` with the first collision of this iteration's envs (``collided`` bool[E]),
    if any, copied from ``buffer`` (which already holds this iteration's row): the env's last
    ``failure_window`` steps, the colliding one last; ``time`` int32[E] is each env's number of
    steps in its episode, the colliding one included, so earlier episodes' steps are marked
    outside it."""
    if not failure_rows_per_batch(cfg):
        return failures
    e, window = cfg.envs_per_model, cfg.failure_window
    rows = cfg.buffer_size // e
    env = jnp.argmax(collided)
    steps_back = jnp.arange(window - 1, -1, -1)
    index = ((iteration - steps_back) % rows) * e + env
    segment = jax.tree.map(lambda x: x[index], buffer)
    slot = jnp.where(collided.any(), failures.count % cfg.failure_segments,
                     cfg.failure_segments)  # out of range: dropped
    steps = jax.tree.map(lambda store, x: store.at[slot].set(x, mode="drop"),
                         failures.steps, segment)
    length = failures.length.at[slot].set(jnp.minimum(time[env], window), mode="drop")
    return Failures(steps, length, failures.count + collided.any())


def flat_steps(failures: Failures) -> NamedTuple:
    """The segments' steps as one buffer of segments × window rows, as ``failure_rows``
    indexes them."""
    return jax.tree.map(lambda x: x.reshape(-1, *x.shape[2:]), failures.steps)


def failure_rows(key: jax.Array, failures: Failures, size: int, cfg: LearnerConfig):
    """``size`` n-step rows into ``flat_steps(failures)``, shaped as the replay ring's
    (``NStepRows``): a written segment uniformly, then a step of its episode
    uniformly; the return stops at the first ``done`` step (the collision at the latest)."""
    window = cfg.failure_window
    k_seg, k_step = jax.random.split(key)
    written = jnp.maximum(jnp.minimum(failures.count, cfg.failure_segments), 1)
    segment = jax.random.randint(k_seg, (size,), 0, written)
    length = jnp.maximum(failures.length[segment], 1)
    start = window - length + jax.random.randint(k_step, (size,), 0, length)
    return nstep_walk(lambda k: segment * window + jnp.minimum(start + k, window - 1),
                      flat_steps(failures).done, cfg)


def splice(batch, failure_batch, failures: Failures):
    """``batch`` with its first rows replaced by ``failure_batch``'s once a collision has been
    recorded (before that, the uniform rows stay)."""
    use = failures.count > 0

    def one(a, f):
        return a.at[:f.shape[0]].set(jnp.where(use, f, a[:f.shape[0]]))

    return jax.tree.map(one, batch, failure_batch)
