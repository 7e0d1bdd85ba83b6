"""Per-step rewards: the shaped utility reward and the fixed reward.

Shaped: R = (p^aₚ − 1) + (s^aₛ − 1) + (h^aₕ − 1) + c with
  p = (900 − d)/900 + 1e-15, d the Manhattan distance from the car centre to the goal point;
  s = max(|dx|, |dy|)/3 of the last move;
  h = (π − δ)/π, δ the angle between the last two moves; a zero move gives h = 0.5;
  c = the off-road cost off road, and the collision reward on a collision.
Fixed: −3 per step on road, −5 off road.

The presets differ only in parameter values (see ``EnvParams``): the reference preset keeps the
original's quirks (p swapped to 640 on the goal step, off-road collisions costing −1, NaN from a
negative p under a fractional exponent recomputed linearly), the paper preset clips p to (0, 1]
and adds a goal bonus that makes the straight full-speed return exactly 0.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxcross.core.types import CAR_H, CAR_W, EnvParams

MAX_SPEED = 3  # px per step
POSITION_SCALE = 900.0  # 640 + 240 + 20: the original's normaliser of the Manhattan distance


class RewardTerms(NamedTuple):
    """The three shaped-reward inputs, each in [0, 1] (before the utility exponent)."""

    speed: jax.Array
    position: jax.Array
    steering: jax.Array


def reward_terms(car, move, last_move, goal, clip_position) -> RewardTerms:
    """Speed, proximity and heading terms of the move ``move`` that brought the car to ``car``."""
    dtype = jnp.result_type(float)
    centre = car + jnp.array([CAR_W // 2, CAR_H // 2])
    d = jnp.sum(jnp.abs(centre - goal)).astype(dtype)
    p = (POSITION_SCALE - d) / POSITION_SCALE + 1e-15
    p = jnp.where(clip_position, jnp.clip(p, jnp.finfo(dtype).tiny, 1.0), p)
    s = jnp.max(jnp.abs(move)).astype(dtype) / 3.0
    return RewardTerms(s, p, heading_term(move, last_move))


def _heading_table() -> np.ndarray:
    """h for every pair of moves in [−3, 3]², computed once in float64 by the original's formula
    δ = arccos(a·b / (|a||b| + 1e-15)), whose rounding the reference traces record. A table is
    exact whatever XLA fuses, and a gather is cheaper than sqrt and arccos per step."""
    span = np.arange(-MAX_SPEED, MAX_SPEED + 1)
    moves = np.stack(np.meshgrid(span, span, indexing="ij"), -1).reshape(-1, 2).astype(float)
    norms = np.linalg.norm(moves, axis=1)
    cos = (moves @ moves.T) / (norms[:, None] * norms[None, :] + 1e-15)
    delta = np.where((norms[:, None] == 0) | (norms[None, :] == 0), np.pi / 2,
                     np.arccos(np.clip(cos, -1.0, 1.0)))
    return (np.pi - delta) / np.pi


_HEADING = _heading_table()
HEADING_VALUES = np.unique(_HEADING)
"""Every value the heading term can take."""
_SIDE = 2 * MAX_SPEED + 1


def heading_term(move: jax.Array, last_move: jax.Array) -> jax.Array:
    """h = (π − δ)/π for the angle δ between two moves; a zero move (either one) gives 0.5."""
    index = lambda m: (m[0] + MAX_SPEED) * _SIDE + (m[1] + MAX_SPEED)  # noqa: E731
    return jnp.asarray(_HEADING, jnp.result_type(float))[index(move), index(last_move)]


def utility(terms: RewardTerms, exponents: jax.Array) -> jax.Array:
    """Σ (termᵢ^aᵢ − 1): the utility-transformed shaped reward without penalties.

    Elementwise: ``exponents[..., i]`` broadcasts against the terms, so one call labels many
    transitions under many variants (``jaxcross.learn.relabel``)."""
    e = exponents.astype(terms.speed.dtype)
    return ((jnp.power(terms.speed, e[..., 0]) - 1.0) + (jnp.power(terms.position, e[..., 1]) - 1.0)
            + (jnp.power(terms.steering, e[..., 2]) - 1.0))


def step_reward(
    terms: RewardTerms,
    *,
    collision: jax.Array,
    offroad: jax.Array,
    goal: jax.Array,
    direction: jax.Array,
    params: EnvParams,
) -> jax.Array:
    """The reward of one step under ``params`` (shaped or fixed, either preset). Elementwise:
    params leaves (with ``exponents`` and ``goal_bonus`` keeping their component as the last
    axis) broadcast against the terms and flags."""
    goal_swap = goal & ~jnp.isnan(params.goal_p_value)
    position = jnp.where(goal_swap, params.goal_p_value, terms.position)
    swapped = terms._replace(position=position)
    shaped = utility(swapped, params.exponents)
    # A negative p under a fractional exponent gives NaN; the original then recomputed linearly.
    linear = swapped.speed + swapped.position + swapped.steering - 3.0
    shaped = jnp.where(jnp.isnan(shaped), linear, shaped)
    return with_penalties(shaped, collision=collision, offroad=offroad, goal=goal,
                          direction=direction, params=params)


def with_penalties(shaped, *, collision, offroad, goal, direction, params: EnvParams):
    """The step reward from its shaped utility (goal swap and NaN fallback applied): the fixed
    reward's step cost instead where ``params`` is fixed, the off-road cost, the collision
    reward, the fixed goal reward and the goal bonus. Elementwise, like ``step_reward``."""
    base = jnp.where(params.shaped, shaped, params.fixed_step_reward)
    reward = base + jnp.where(offroad, params.offroad_cost, 0.0)
    hit = collision & ~(offroad & params.offroad_masks_collision)
    reward = jnp.where(hit, params.collision_reward, reward)
    fixed_goal = goal & ~params.shaped & ~jnp.isnan(params.fixed_goal_reward)
    reward = jnp.where(fixed_goal, params.fixed_goal_reward, reward)
    bonus_here = jnp.where(direction == 0, params.goal_bonus[..., 0], params.goal_bonus[..., 1])
    bonus = jnp.where(goal & ~hit, bonus_here, 0.0)
    return reward + bonus
