"""The crossing environment as pure functions: reset, step, auto-reset.

Contract (gymnax style, one env; ``jax.vmap`` over keys, states, actions and params)::

    obs, state = reset(key, params)
    obs, state, reward, terminated, truncated, info = step(key, state, action, params)

Step order, as in the original: car moves → pedestrian moves → observation → reward (collision,
off-road, goal) → time + 1 → episode end (collision, goal, time limit) → an off-screen pedestrian
is removed. A masked-out (or out-of-range) action is a documented no-op: the car stays put, as if
action 24 had been taken, and ``info["valid_action"]`` is False.

``step`` draws the pedestrian's randomness from ``key``; ``step_with_draws`` takes the uniform
draw explicitly (conformance tests feed the original's recorded draws), and
``step_with_pedestrian`` moves the pedestrian by a given displacement (keyboard control).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxcross import dynamics
from jaxcross.reward import reward_terms, step_reward
from jaxcross.types import (
    CAR_H,
    CAR_W,
    NOOP,
    NUM_ACTIONS,
    PED_H,
    PED_W,
    EnvParams,
    EnvState,
    Observation,
    check_params,
)

KEYBOARD_SPAWN = (312.0, 408.0)  # top-left of a 16×25 pedestrian centred on (320, 420)


def _float():
    return jnp.result_type(float)


def observe(state: EnvState) -> Observation:
    """The 14 raw numbers and the action mask of ``state``."""
    ped = jnp.where(
        state.ped_present,
        jnp.concatenate([state.ped, jnp.array([PED_W, PED_H], state.ped.dtype)]),
        jnp.zeros(4, state.ped.dtype),
    )
    features = jnp.concatenate(
        [
            state.car.astype(jnp.float32),
            jnp.array([CAR_W, CAR_H, 0, 0, 0, 0], jnp.float32),
            ped.astype(jnp.float32),
            dynamics.goal_point(state.direction).astype(jnp.float32),
        ]
    )
    return Observation(features, dynamics.action_mask(state.car))


def initial_state(direction, ped, params: EnvParams) -> EnvState:
    """The state at time 0 for a direction and a pedestrian top-left."""
    del params  # the start does not depend on the preset; kept for a uniform signature
    direction = jnp.asarray(direction, jnp.int32)
    return EnvState(
        car=dynamics.car_start(direction),
        last_move=jnp.zeros(2, jnp.int32),
        ped=jnp.asarray(ped, _float()),
        ped_heading=jnp.zeros((), _float()),
        ped_present=jnp.array(True),
        direction=direction,
        time=jnp.zeros((), jnp.int32),
    )


def reset_to(key: jax.Array, params: EnvParams, direction) -> tuple[Observation, EnvState]:
    """Reset with a given direction (0 left→right, 1 right→left) and a random spawn."""
    check_params(params)
    draws = jax.random.uniform(key, (2,), _float())
    state = initial_state(direction, dynamics.spawn_pedestrian(draws, _float()), params)
    return observe(state), state


def reset(key: jax.Array, params: EnvParams) -> tuple[Observation, EnvState]:
    """Reset with the direction drawn uniformly."""
    k_direction, k_spawn = jax.random.split(key)
    return reset_to(k_spawn, params, jax.random.randint(k_direction, (), 0, 2))


def advance(state: EnvState, action, ped, ped_heading, params: EnvParams):
    """Apply a car action given where the pedestrian moves to; the shared core of every step."""
    check_params(params)
    action = jnp.asarray(action, jnp.int32)
    in_range = (action >= 0) & (action < NUM_ACTIONS)
    valid = in_range & dynamics.action_mask(state.car)[jnp.clip(action, 0, NUM_ACTIONS - 1)]
    action = jnp.where(valid, action, NOOP)
    move = dynamics.car_move(action)
    car = state.car + move

    collision = dynamics.collides(car, ped, state.ped_present)
    offroad = ~dynamics.on_road(car)
    goal = dynamics.reached_goal(car, state.direction)
    terms = reward_terms(
        car, move, state.last_move, dynamics.goal_point(state.direction), params.clip_position
    )
    reward = step_reward(
        terms, collision=collision, offroad=offroad, goal=goal, direction=state.direction,
        params=params,
    )
    time = state.time + 1
    timeout = time >= params.time_limit[state.direction]
    terminated = collision | goal | (timeout & params.timeout_terminal)
    truncated = timeout & ~terminated

    shown = state.replace(car=car, last_move=move, ped=ped, ped_heading=ped_heading, time=time)
    obs = observe(shown)
    stays = dynamics.ped_fully_on_screen(ped) | terminated | truncated
    next_state = shown.replace(ped_present=state.ped_present & stays)
    info = {
        "goal": goal,
        "collision": collision,
        "offroad": offroad,
        "timeout": timeout,
        "valid_action": valid,
        "action": action,
        "speed_term": terms.speed,
        "position_term": terms.position,
        "steering_term": terms.steering,
    }
    return obs, next_state, reward.astype(_float()), terminated, truncated, info


def step_with_draws(state: EnvState, action, draw, params: EnvParams):
    """``step`` with the pedestrian's uniform draw given explicitly."""
    ped, heading = dynamics.random_ped_step(
        state.ped, state.ped_heading, jnp.asarray(draw, _float()), params
    )
    return advance(state, action, ped, heading, params)


def step(key: jax.Array, state: EnvState, action, params: EnvParams):
    """One step with the random pedestrian."""
    return step_with_draws(state, action, jax.random.uniform(key, (), _float()), params)


def step_with_pedestrian(state: EnvState, action, ped_move, params: EnvParams):
    """One step with the pedestrian moved by ``ped_move`` px (keyboard control)."""
    ped = state.ped + jnp.asarray(ped_move, state.ped.dtype)
    return advance(state, action, ped, state.ped_heading, params)


AUTO_RESET_DRAWS = 4  # pedestrian step, direction, spawn x, spawn y


def step_auto_with_draws(state: EnvState, action, draws, params: EnvParams):
    """``step_auto`` with its four uniform draws given explicitly (one pedestrian step, then the
    direction and the spawn of the next episode). Training loops draw these for every env at
    once, which is much cheaper on a CPU than splitting a key per env per step."""
    draws = jnp.asarray(draws, _float())
    obs, stepped, reward, terminated, truncated, info = step_with_draws(
        state, action, draws[0], params
    )
    direction = (draws[1] >= 0.5).astype(jnp.int32)
    fresh = initial_state(direction, dynamics.spawn_pedestrian(draws[2:], _float()), params)
    done = terminated | truncated
    next_state = jax.tree.map(lambda new, old: jnp.where(done, new, old), fresh, stepped)
    next_obs = jax.tree.map(
        lambda new, old: jnp.where(done, new, old), observe(fresh), obs
    )
    return next_obs, next_state, reward, terminated, truncated, {**info, "final_obs": obs}


def step_auto(key: jax.Array, state: EnvState, action, params: EnvParams):
    """``step`` that resets finished episodes; ``info["final_obs"]`` keeps the last observation
    of the finished episode for the learner, the returned obs is then the new episode's first."""
    draws = jax.random.uniform(key, (AUTO_RESET_DRAWS,), _float())
    return step_auto_with_draws(state, action, draws, params)
