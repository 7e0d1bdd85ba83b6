"""Exploring starts: a share of training episodes begins with the car at a random place on the
road instead of at its start.

Why: a greedy car that leaves its lane (to pass a pedestrian, say) reaches states that its
training data hardly holds, and a Q-network's guesses there can hold it in a loop: in
``runs/d12`` the base model dithered 1–3 px above the goal's rectangle for 300 steps (15% of
the paper pedestrian's left→right episodes), and a variant sat at the left screen edge 12 px
below its goal until the time limit. Starting some episodes off the usual path puts those
states in the replay buffer with their true returns (Sutton & Barto's "exploring starts").
The env itself is untouched: evaluation, the experiment and the recorded traces all start as
the presets say; only the learners' auto-reset episodes are moved.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxcross.core.draws import uniform
from jaxcross.core.env import observe
from jaxcross.core.types import EnvState, Observation

START_DRAWS = 3
"""Uniform draws per env per step: the coin, then the car's left and top."""
CAR_LEFT = (1, 580)
"""The car's left edge at a random start: on screen, and short of either direction's goal
(left→right reaches it past 580, right→left at 0 or less)."""
CAR_TOP = (165, 285)
"""Its top edge: the car overlaps the road (192–288), lanes and swerves both."""


def explore_starts(draws: jax.Array, state: EnvState, obs: Observation, fresh: jax.Array,
                   share: float) -> tuple[EnvState, Observation]:
    """Batched env ``state`` / ``obs`` [E, ...] with the car moved to a uniform random place
    (``CAR_LEFT`` × ``CAR_TOP``) in the envs where an episode has just begun (``fresh``), each
    with probability ``share``; ``draws`` float[E, START_DRAWS] in [0, 1)."""
    moved = fresh & (draws[:, 0] < share)
    left = CAR_LEFT[0] + jnp.floor(draws[:, 1] * (CAR_LEFT[1] - CAR_LEFT[0] + 1))
    top = CAR_TOP[0] + jnp.floor(draws[:, 2] * (CAR_TOP[1] - CAR_TOP[0] + 1))
    car = jnp.stack([left, top], -1).astype(state.car.dtype)
    state = state.replace(car=jnp.where(moved[:, None], car, state.car))
    pick = lambda new, old: jnp.where(  # noqa: E731
        moved.reshape(moved.shape + (1,) * (new.ndim - 1)), new, old)
    return state, jax.tree.map(pick, jax.vmap(observe)(state), obs)


def random_starts(key: jax.Array, state: EnvState, obs: Observation, fresh: jax.Array,
                  share: float) -> tuple[EnvState, Observation]:
    """``explore_starts`` with its draws made from ``key``: what the learners call after each
    step. A ``share`` of 0 (static) returns the envs as they are and draws nothing, so a run
    without exploring starts takes exactly the path it took before they existed."""
    if share <= 0:
        return state, obs
    return explore_starts(uniform(key, (fresh.shape[0], START_DRAWS)), state, obs, fresh, share)
