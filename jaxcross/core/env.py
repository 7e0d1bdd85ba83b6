"""The crossing environment as pure functions: reset, step, auto-reset.

Contract (gymnax style, one env; ``jax.vmap`` over keys, states, actions and params)::

    obs, state = reset(key, params)
    obs, state, reward, terminated, truncated, info = step(key, state, action, params)

Step order, as in the original: car moves → pedestrian moves → observation → reward (collision,
off-road, goal) → time + 1 → episode end (collision, goal, time limit) → an off-screen pedestrian
is removed. A masked-out action, an out-of-range one or a float action that is not a whole number
in 0..24 (NaN, ±inf, −0.5, 3.7: ``action_id``) is a documented no-op: the car stays put, as if
action 24 had been taken, ``info["action"]`` is 24 and ``info["valid_action"]`` is False — a
jitted step cannot raise, so the flag is how it says so. Params are checked (``check_params``)
wherever they are concrete; under ``jit`` check them before (the presets' constructors do).

``step`` draws the pedestrian's randomness from ``key``; ``step_with_draws`` takes the uniform
draws explicitly (conformance tests feed the original's recorded draws), and
``step_with_pedestrian`` moves the pedestrian by a given displacement (keyboard control).

Pedestrians (``EnvParams.ped_model``): the original's random walk (reference), the paper's
steady 2 px/step walk (heading), or a participant-like walker whose style — start delay, duty
cycle, pauses, sidesteps, steps back, caution at the kerb, kerb waits, clamping to the screen —
is drawn per episode from ranges in the params (``jaxcross.core.dynamics.walker_step``); a walker
params may hand a share of its episodes to the heading walk (a mixture).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxcross.core import dynamics
from jaxcross.core.reward import reward_terms, step_reward
from jaxcross.core.types import (
    CAR_H,
    CAR_W,
    HEADING_PED,
    NOOP,
    NUM_ACTIONS,
    PED_H,
    PED_W,
    WALKER_PED,
    WALKER_SIZE,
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
            jnp.array([CAR_W, CAR_H], jnp.float32),
            state.ped_motion.astype(jnp.float32),
            state.car_motion.astype(jnp.float32),
            ped.astype(jnp.float32),
            dynamics.goal_point(state.direction).astype(jnp.float32),
        ]
    )
    return Observation(features, dynamics.action_mask(state.car))


def initial_state(direction, ped, params: EnvParams, *, kind=None, walker=None) -> EnvState:
    """The state at time 0 for a direction and a pedestrian top-left; ``kind`` (default: the
    params' pedestrian model) and ``walker`` (the walker's style, default all zeros: a walker
    that stands still) set the episode's pedestrian."""
    direction = jnp.asarray(direction, jnp.int32)
    kind = params.ped_model if kind is None else kind
    walker = jnp.zeros(WALKER_SIZE, _float()) if walker is None else walker
    return EnvState(
        car=dynamics.car_start(direction),
        last_move=jnp.zeros(2, jnp.int32),
        ped=jnp.asarray(ped, _float()),
        ped_heading=jnp.zeros((), _float()),
        ped_present=jnp.array(True),
        direction=direction,
        time=jnp.zeros((), jnp.int32),
        ped_kind=jnp.asarray(kind, jnp.int32),
        walker=jnp.asarray(walker, _float()),
        ped_pause=jnp.zeros((), jnp.int32),
        ped_side=jnp.zeros((), jnp.int32),
        ped_kerb=jnp.array(False),
        ped_go=jnp.array(False),
        ped_motion=jnp.zeros(2, _float()),
        car_motion=jnp.zeros(2, jnp.int32),
    )


# spawn x, spawn y, heading-share coin, mixture component, style, caution coin
RESET_DRAWS = 4 + WALKER_SIZE + 1


def initial_state_with_draws(direction, draws, params: EnvParams) -> EnvState:
    """A random episode start from ``RESET_DRAWS`` uniforms: the pedestrian's spawn (the
    original's ±2 px around (320, 420); a walker starts where the keyboard pedestrian does),
    its model for this episode and, for a walker, its style."""
    draws = jnp.asarray(draws, _float())
    walks = (params.ped_model == WALKER_PED) & (draws[2] >= params.heading_share)
    kind = jnp.where((params.ped_model == WALKER_PED) & ~walks, HEADING_PED, params.ped_model)
    spawn = jnp.where(walks, jnp.asarray(KEYBOARD_SPAWN, _float()),
                      dynamics.spawn_pedestrian(draws[:2], _float()))
    walker = dynamics.sample_walker(draws[3:], params)
    return initial_state(direction, spawn, params, kind=kind, walker=walker)


def reset_to(key: jax.Array, params: EnvParams, direction) -> tuple[Observation, EnvState]:
    """Reset with a given direction (0 left→right, 1 right→left) and a random spawn."""
    check_params(params)
    state = initial_state_with_draws(
        direction, jax.random.uniform(key, (RESET_DRAWS,), _float()), params)
    return observe(state), state


def reset(key: jax.Array, params: EnvParams) -> tuple[Observation, EnvState]:
    """Reset with the direction drawn uniformly."""
    k_direction, k_spawn = jax.random.split(key)
    return reset_to(k_spawn, params, jax.random.randint(k_direction, (), 0, 2))


def action_id(action) -> tuple[jax.Array, jax.Array]:
    """(int32 id, well-formed): whether ``action`` names one of the 25 actions, and its id (the
    no-op where it does not). Tested in the action's own dtype before any cast: a float action
    is well-formed only if it is a whole number in 0..24, so NaN, ±inf, −0.5 or 3.7 — which a
    cast to int32 would turn into 0 or 3 under ``jit`` — are invalid actions, never action 0;
    an int64 beyond int32 cannot wrap into range either."""
    action = jnp.asarray(action)
    in_range = (action >= 0) & (action < NUM_ACTIONS)
    if jnp.issubdtype(action.dtype, jnp.floating):
        in_range = in_range & (action == jnp.floor(action))  # NaN fails every comparison
    elif not jnp.issubdtype(action.dtype, jnp.integer):
        raise TypeError(f"an action must be an integer id in 0..{NUM_ACTIONS - 1}, got dtype "
                        f"{action.dtype}")
    return jnp.where(in_range, action, NOOP).astype(jnp.int32), in_range


def advance(state: EnvState, action, walked: dynamics.PedMove, params: EnvParams):
    """Apply a car action given where the pedestrian moves to; the shared core of every step."""
    check_params(params)
    action, well_formed = action_id(action)
    valid = well_formed & dynamics.action_mask(state.car)[action]
    action = jnp.where(valid, action, NOOP)
    move = dynamics.car_move(action)
    car = state.car + move

    ped = walked.ped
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

    shown = state.replace(car=car, last_move=move, ped=ped, ped_heading=walked.heading, time=time,
                          ped_pause=walked.pause, ped_side=walked.side, ped_kerb=walked.kerb,
                          ped_go=walked.go,
                          ped_motion=jnp.where(params.observe_motion & state.ped_present,
                                               ped - state.ped, 0.0).astype(state.ped.dtype),
                          car_motion=jnp.where(params.observe_car_motion, move, 0))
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


def step_with_draws(state: EnvState, action, draws, params: EnvParams):
    """``step`` with the pedestrian's uniform draws given explicitly: ``PED_DRAWS`` of them, or
    one scalar (the reference and heading pedestrians use only the first; a scalar leaves the
    walker's other draws at 0.5)."""
    draws = jnp.asarray(draws, _float())
    if draws.ndim == 0:
        draws = jnp.concatenate([draws[None], jnp.full(dynamics.PED_DRAWS - 1, 0.5, _float())])
    return advance(state, action, dynamics.pedestrian_step(state, draws, params), params)


def step(key: jax.Array, state: EnvState, action, params: EnvParams):
    """One step with the random pedestrian."""
    draws = jax.random.uniform(key, (dynamics.PED_DRAWS,), _float())
    return step_with_draws(state, action, draws, params)


def step_with_pedestrian(state: EnvState, action, ped_move, params: EnvParams):
    """One step with the pedestrian moved by ``ped_move`` px (keyboard control)."""
    ped = state.ped + jnp.asarray(ped_move, state.ped.dtype)
    walked = dynamics.PedMove(ped, state.ped_heading, state.ped_pause, state.ped_side,
                              state.ped_kerb, state.ped_go)
    return advance(state, action, walked, params)


# step_auto_with_draws' uniforms: the pedestrian's step, then the next episode's direction
# (index DIRECTION_DRAW, ≥ 0.5 → right→left) and start.
DIRECTION_DRAW = dynamics.PED_DRAWS
AUTO_RESET_DRAWS = dynamics.PED_DRAWS + 1 + RESET_DRAWS


def step_auto_with_draws(state: EnvState, action, draws, params: EnvParams):
    """``step_auto`` with its ``AUTO_RESET_DRAWS`` uniforms given explicitly (the pedestrian's
    step, then the direction and the start of the next episode). Training loops draw these for
    every env at once, which is much cheaper on a CPU than splitting a key per env per step."""
    draws = jnp.asarray(draws, _float())
    obs, stepped, reward, terminated, truncated, info = step_with_draws(
        state, action, draws[:DIRECTION_DRAW], params
    )
    direction = (draws[DIRECTION_DRAW] >= 0.5).astype(jnp.int32)
    fresh = initial_state_with_draws(direction, draws[DIRECTION_DRAW + 1:], params)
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
