"""Exploring starts (``jaxcross.learn.starts``): which episodes move, where the car goes, and
that the learners' envs really begin there."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxcross.core.env import observe, reset
from jaxcross.core.presets import make_params
from jaxcross.core.types import CAR_START
from jaxcross.learn import dqn, relabel, sharding, trainer
from jaxcross.learn.starts import CAR_LEFT, CAR_TOP, START_DRAWS, explore_starts

PARAMS = make_params("paper", pedestrian="mixture", observe_motion=True)


def _envs(n):
    return jax.vmap(reset, in_axes=(0, None))(jax.random.split(jax.random.key(0), n), PARAMS)


def test_only_fresh_episodes_under_the_share_move_and_their_observation_follows():
    obs, state = _envs(4)
    draws = jnp.array([[0.1, 0.0, 0.0],    # fresh, coin under the share: moves to the corner
                       [0.1, 0.999, 0.999],  # fresh, moves to the far corner
                       [0.9, 0.5, 0.5],    # fresh, coin over the share: stays
                       [0.1, 0.5, 0.5]])   # not fresh: stays
    fresh = jnp.array([True, True, True, False])
    moved, moved_obs = explore_starts(draws, state, obs, fresh, share=0.5)
    cars = np.asarray(moved.car)
    np.testing.assert_array_equal(cars[0], [CAR_LEFT[0], CAR_TOP[0]])
    np.testing.assert_array_equal(cars[1], [CAR_LEFT[1], CAR_TOP[1]])
    np.testing.assert_array_equal(cars[2:], np.asarray(state.car)[2:])
    again = jax.vmap(observe)(moved)
    np.testing.assert_array_equal(np.asarray(moved_obs.features), np.asarray(again.features))
    np.testing.assert_array_equal(np.asarray(moved_obs.action_mask),
                                  np.asarray(again.action_mask))
    # everything but the car is the episode's own start
    np.testing.assert_array_equal(np.asarray(moved.ped), np.asarray(state.ped))
    np.testing.assert_array_equal(np.asarray(moved.time), np.asarray(state.time))


def test_random_starts_are_on_the_road_and_short_of_the_goal():
    obs, state = _envs(2_000)
    draws = jax.random.uniform(jax.random.key(1), (2_000, START_DRAWS))
    moved, _ = explore_starts(draws, state, obs, jnp.ones(2_000, bool), share=1.0)
    left, top = np.asarray(moved.car).T
    assert left.min() >= CAR_LEFT[0] and left.max() <= CAR_LEFT[1]
    assert top.min() >= CAR_TOP[0] and top.max() <= CAR_TOP[1]
    assert len(np.unique(left)) > 400 and len(np.unique(top)) > 100  # spread, not a few spots
    # the car overlaps the road (192..288) and no start is already a goal
    assert (top < 288).all() and (top + 30 > 192).all()
    assert not (((left > 580) & (np.asarray(moved.direction) == 0))
                | ((left <= 0) & (np.asarray(moved.direction) == 1))).any()


ITERATIONS, ENVS = 700, 8


def _cfg(share: float) -> trainer.LearnerConfig:
    return trainer.LearnerConfig(hidden=(8,), envs_per_model=ENVS, buffer_size=ITERATIONS * ENVS,
                                 batch_size=8, learning_starts=10**9, iterations=ITERATIONS,
                                 chunk_iterations=ITERATIONS, random_starts=share)


def _first_cars(buffer) -> list[tuple[int, int]]:
    """The car's place at the first step of every episode that began during the chunk (one
    model's or group's replay buffer: rows of ``ENVS`` transitions, one row per iteration)."""
    done = np.asarray(buffer.done)[0].reshape(ITERATIONS, ENVS)
    cars = np.asarray(buffer.obs)[0, :, :2].reshape(ITERATIONS, ENVS, 2).astype(int)
    seen = [tuple(c) for c in cars[1:][done[:-1]]]
    assert seen, f"no episode ended in {ITERATIONS} steps"
    return seen


def test_both_learners_start_that_share_of_their_episodes_off_the_usual_path():
    starts = {tuple(c) for c in CAR_START}
    mesh = sharding.model_mesh(1)
    keys = jnp.stack([jax.random.key(2)])
    params = jax.tree.map(lambda x: x[None], PARAMS)
    for share in (0.0, 1.0):
        models = trainer.make_chunk(_cfg(share), mesh)(
            trainer.init_models(keys, params, _cfg(share)), params)
        off_path = [c not in starts for c in _first_cars(models.buffer)]
        assert all(off_path) if share else not any(off_path)

    heads = jax.tree.map(lambda x: jnp.stack([x, x])[None], PARAMS)  # one group of two heads
    net = relabel.heads_from_net(dqn.init_network(jax.random.key(4), (8,)), 2)
    groups = relabel.init_groups(keys, heads, _cfg(1.0), jax.tree.map(lambda x: x[None], net),
                                 jnp.zeros((1, 2)))
    groups = relabel.make_chunk(_cfg(1.0), mesh)(groups, heads)
    assert all(c not in starts for c in _first_cars(groups.buffer))
