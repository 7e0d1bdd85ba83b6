"""Failure replay (``jaxcross.learn.replay``): what a collision's segment holds, where its
n-step rows lie, and how a batch takes them."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxcross.core.presets import make_params
from jaxcross.core.types import OBS_SIZE, stack_params
from jaxcross.learn import replay, trainer
from jaxcross.learn.config import LearnerConfig

ENVS, ROWS, WINDOW = 2, 16, 8
CFG = LearnerConfig(envs_per_model=ENVS, buffer_size=ENVS * ROWS, batch_size=20, n_step=3,
                    failure_share=0.25, failure_window=WINDOW, failure_segments=4)


def _buffer(iteration: int, done_at=()) -> trainer.Buffer:
    """A ring written up to ``iteration``: every transition's obs[0] is 10 × the iteration that
    wrote it + its env, so a gathered row names where it came from; ``done_at`` (iteration,
    env) pairs end episodes."""
    obs = np.zeros((ENVS * ROWS, OBS_SIZE), np.float32)
    done = np.zeros(ENVS * ROWS, bool)
    for it in range(iteration + 1):
        for env in range(ENVS):
            obs[(it % ROWS) * ENVS + env, 0] = 10 * it + env
            done[(it % ROWS) * ENVS + env] = (it, env) in done_at
    n = ENVS * ROWS
    return trainer.Buffer(jnp.asarray(obs), jnp.zeros(n, jnp.int32), jnp.ones(n, jnp.float32),
                          jnp.asarray(obs), jnp.asarray(done), jnp.asarray(done))


def _recorded(iteration=20, time=5):
    """Env 1 collides at ``iteration``, ``time`` steps into its episode."""
    buffer = _buffer(iteration, done_at={(iteration - time, 1), (iteration, 1)})
    failures = replay.init_failures(buffer, CFG)
    collided = jnp.array([False, True])
    return replay.record(failures, buffer, iteration, collided, jnp.array([40, time]), CFG), buffer


def test_a_collision_keeps_its_envs_last_steps_in_order_and_how_many_are_its_episodes():
    failures, buffer = _recorded(iteration=20, time=5)
    assert int(failures.count) == 1 and int(failures.length[0]) == 5
    # Iterations 13..20 of env 1, the ring having wrapped (row 20 % 16 = 4), the collision last.
    np.testing.assert_array_equal(np.asarray(failures.steps.obs[0, :, 0]),
                                  [10 * it + 1 for it in range(13, 21)])
    assert bool(failures.steps.done[0, -1])
    # An iteration without a collision writes nothing.
    again = replay.record(failures, buffer, 21, jnp.array([False, False]), jnp.array([41, 1]),
                          CFG)
    assert int(again.count) == 1
    np.testing.assert_array_equal(np.asarray(again.steps.obs), np.asarray(failures.steps.obs))


def test_the_oldest_segment_is_overwritten_once_the_ring_is_full():
    buffer = _buffer(30)
    failures = replay.init_failures(buffer, CFG)
    for it in range(20, 25):  # five collisions of env 0 into four segments
        failures = replay.record(failures, buffer, it, jnp.array([True, False]),
                                 jnp.array([WINDOW, 3]), CFG)
    assert int(failures.count) == 5
    last = np.asarray(failures.steps.obs[:, -1, 0])
    np.testing.assert_array_equal(last, [240, 210, 220, 230])  # segment 0 now holds the fifth


def test_failure_rows_start_inside_the_collisions_episode_and_stop_at_the_collision():
    failures, _ = _recorded(iteration=20, time=5)
    rows = replay.failure_rows(jax.random.key(0), failures, 500, CFG)
    starts = np.asarray(rows.first)
    # Only the episode's 5 steps (window rows 3..7) are drawn, each of them.
    assert set(starts.tolist()) == set(range(WINDOW - 5, WINDOW))
    index, alive = np.asarray(rows.index), np.asarray(rows.alive)
    assert (index[alive] <= WINDOW - 1).all()
    # A row starting at the collision has one live step and a discount of γ.
    at_collision = starts == WINDOW - 1
    assert alive[:, at_collision].sum(0).tolist() == [1] * at_collision.sum()
    np.testing.assert_allclose(np.asarray(rows.discount)[at_collision], CFG.gamma)
    # Two steps before it: all three steps live, the last one the collision.
    two_before = starts == WINDOW - 3
    assert alive[:, two_before].all()
    assert (np.asarray(rows.last)[two_before] == WINDOW - 1).all()


def test_a_batchs_first_rows_come_from_the_failures_once_there_are_any():
    failures, buffer = _recorded(iteration=20, time=5)
    m = replay.failure_rows_per_batch(CFG)
    assert m == 5
    batch = trainer.sample_batch(jax.random.key(1), buffer, 20, CFG, failures)
    kept = {10 * it + 1 for it in range(16, 21)}
    assert set(np.asarray(batch.obs[:m, 0]).tolist()) <= kept
    empty = replay.init_failures(buffer, CFG)
    uniform = trainer.sample_batch(jax.random.key(1), buffer, 20, CFG, empty)
    k_uniform, _ = jax.random.split(jax.random.key(1))
    rows = replay.nstep_rows(k_uniform, buffer.done, 20, CFG)
    np.testing.assert_array_equal(np.asarray(uniform.obs), np.asarray(buffer.obs[rows.first]))
    # The rest of the batch is the uniform draw either way.
    np.testing.assert_array_equal(np.asarray(batch.obs[m:]), np.asarray(uniform.obs[m:]))


def test_training_with_failure_replay_records_its_collisions():
    """A short run from scratch: exploration collides, the collisions are recorded, and every
    loss stays finite; without failure replay the same run records none."""
    cfg = LearnerConfig(hidden=(16,), envs_per_model=16, buffer_size=4096, batch_size=32,
                        learning_starts=256, iterations=1500, chunk_iterations=1500, n_step=3,
                        failure_share=0.25, failure_segments=64)
    params = stack_params([make_params("paper", (0, 0, 0))])
    for share in (0.25, 0.0):
        run = dataclasses.replace(cfg, failure_share=share)
        models = trainer.init_models(jnp.stack([jax.random.key(3)]), params, run)
        chunk = trainer.make_chunk(run, jax.sharding.Mesh(np.array(jax.devices()[:1]),
                                                           ("model",)))
        out = chunk(models, params)
        collisions = float(out.stats.collisions[0])
        if share:
            assert collisions > 0
            assert int(out.failures.count[0]) > 0
            assert int(out.failures.count[0]) <= collisions
            assert np.isfinite(float(out.stats.loss[0]))
        else:
            assert int(out.failures.count[0]) == 0
