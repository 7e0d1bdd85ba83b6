"""The env's jitted steps behind the Gymnasium API: one env (its walker's draws taken
``DRAW_BLOCK`` steps at a time) and a vector of envs, with the info packed into two arrays."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxcross.core import env as core
from jaxcross.core.draws import uniform
from jaxcross.core.dynamics import PED_DRAWS
from jaxcross.core.shield import shield_mask
from jaxcross.core.types import OBS_SIZE

DRAW_BLOCK = 256  # a single env draws its pedestrian's randomness this many steps at a time
FLOAT_INFO = ("speed_term", "position_term", "steering_term")
BOOL_INFO = ("goal", "collision", "offroad", "timeout", "valid_action")
INT_INFO = (*BOOL_INFO, "action")
INFO_KEYS = (*INT_INFO, *FLOAT_INFO)


_SHIELD = jax.jit(jax.vmap(shield_mask))


def handed_masks(features, mask, shield: bool) -> np.ndarray:
    """Host action masks (bool [..., 25]) as handed out: with ``shield``, narrowed by the
    safety shield (``jaxcross.core.shield``) from the raw observations ``features`` [..., 14]."""
    mask = np.asarray(mask, bool)
    if not shield:
        return mask
    flat = np.asarray(features, np.float32).reshape(-1, OBS_SIZE)
    return np.asarray(_SHIELD(flat, mask.reshape(-1, mask.shape[-1]))).reshape(mask.shape)


def seed_to_key(seed: int) -> jax.Array:
    """A JAX key from a non-negative integer seed of any size: ``jax.random.key`` of its low 32
    bits, folded with each further 32-bit chunk (so seeds ≥ 2³² do not collide)."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    seed = int(seed)
    key = jax.random.key(seed & 0xFFFFFFFF)
    seed >>= 32
    while seed:
        key = jax.random.fold_in(key, seed & 0xFFFFFFFF)
        seed >>= 32
    return key


def _reset_one(key, params, direction):
    """Split off a reset key; direction < 0 draws it as ``jaxcross.reset`` does."""
    key, sub = jax.random.split(key)
    k_direction, k_spawn = jax.random.split(sub)
    drawn = jax.random.randint(k_direction, (), 0, 2)
    obs, state = core.reset_to(k_spawn, params, jnp.where(direction < 0, drawn, direction))
    return key, obs, state


def _draw_block(key):
    """The next ``DRAW_BLOCK`` pedestrian draws of a single env, and the key after them."""
    key, sub = jax.random.split(key)
    return key, uniform(sub, (DRAW_BLOCK, PED_DRAWS), jnp.result_type(float))


def _step_packed(state, action, draw, params):
    """``step_with_draws`` with its outputs packed into two arrays (one host transfer)."""
    obs, state, reward, terminated, truncated, info = core.step_with_draws(
        state, action, draw, params)
    dtype = jnp.result_type(float)  # float64 under jax_enable_x64: the reward keeps its bits
    floats = jnp.concatenate([
        obs.features.astype(dtype),
        jnp.stack([reward, *(info[k] for k in FLOAT_INFO)]).astype(dtype),
    ])
    ints = jnp.concatenate([
        obs.action_mask.astype(jnp.int32),
        jnp.stack([terminated, truncated, *(info[k] for k in INT_INFO)]).astype(jnp.int32),
    ])
    return state, floats, ints


def _vector_reset(keys, params, direction):
    _, obs, state = jax.vmap(_reset_one, in_axes=(0, None, None))(keys, params, direction)
    return obs, state


def _vector_step(key, states, actions, params, direction):
    key, sub = jax.random.split(key)
    draws = uniform(sub, (actions.shape[0], core.AUTO_RESET_DRAWS))
    # This draw picks the next episode's direction (≥ 0.5 → right→left); pin it if fixed.
    d = core.DIRECTION_DRAW
    draws = draws.at[:, d].set(jnp.where(direction < 0, draws[:, d], direction))
    step = jax.vmap(core.step_auto_with_draws, in_axes=(0, 0, 0, None))
    return (key, *step(states, actions, draws, params))



RESET = jax.jit(_reset_one)
DRAW_NEXT = jax.jit(_draw_block)
STEP = jax.jit(_step_packed)
VECTOR_RESET = jax.jit(_vector_reset)
VECTOR_STEP = jax.jit(_vector_step)
