"""The two presets, θ ↦ exponent, Eq. 4 (Likert rating ↦ θ) and the 125-variant grid.

* ``reference`` — the original simulator step for step, quirks included.
* ``paper`` (default) — what the paper describes, with the simulator's defects fixed: a 2 px/step
  pedestrian the car can always escape, a finite collision penalty worse than any collision-free
  return, a goal bonus that makes the straight full-speed return exactly 0, p clipped to (0, 1],
  and a time limit of the distance to the goal at speed 1 plus one step, as a truncation.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from jaxcross.reward import POSITION_SCALE
from jaxcross.types import CAR_H, CAR_START, CAR_W, GOAL_POINT, REWARD_KINDS, EnvParams

THETAS = (-2, -1, 0, 1, 2)
TERMS = ("speed", "position", "steering")
PRESETS = ("paper", "reference")
LIKERT_MIN, LIKERT_MAX = -3.0, 3.0
LIKERT_THRESHOLDS = (0.6, 1.8)  # Eq. 4

REFERENCE_TIME_LIMIT = 641
REFERENCE_GOAL_P = 640.0  # the original's swapped goal constants
REFERENCE_FIXED_GOAL = 106.8328125
FIXED_STEP, FIXED_OFFROAD = -3.0, -5.0
SHAPED_OFFROAD = -1.0
# The paper's collision penalty: this many times the worst collision-free return. Any factor
# ≥ 1 ranks every collision below every collision-free episode; a larger one also makes a
# policy that trades a small collision risk for speed (the speed- and proximity-loving
# variants) a poor bargain.
PAPER_COLLISION_MARGIN = 3.0
PAPER_PED_SPEED = 2.0
PAPER_PED_TURN = 0.1  # rad per step, at most
PAPER_PED_MAX_HEADING = math.pi / 6  # the heading stays within ±30° of "up"


class Variant(NamedTuple):
    """One of the 125 shaped-reward variants."""

    theta: tuple[int, int, int]  # (speed, position, steering), each in {-2..2}
    exponents: tuple[float, float, float]
    name: str  # as in the original: "{speed}_{position}_{steering}", e.g. "0.33_2.0_3.0"


def theta_to_exponent(theta):
    """θ ∈ {−2..2} ↦ utility exponent (1 + |θ|)^sign(θ): 1/3, 1/2, 1, 2, 3."""
    t = np.asarray(theta)
    if not np.all(np.isin(t, THETAS)):
        raise ValueError(f"theta must be integers in {{-2, -1, 0, 1, 2}}, got {theta!r}")
    exponent = (1.0 + np.abs(t)) ** np.sign(t).astype(float)
    return float(exponent) if exponent.ndim == 0 else exponent


def exponent_label(exponent: float) -> str:
    """The original's two-decimal spelling of an exponent: 0.33, 0.5, 1.0, 2.0, 3.0."""
    return str(round(float(exponent), 2))


def likert_to_theta(rating):
    """Eq. 4: a continuous rating in [−3, 3] ↦ θ ∈ {−2..2}.

    Intervals as in the paper: [−3, −1.8] → −2, (−1.8, −0.6] → −1, (−0.6, 0.6) → 0,
    [0.6, 1.8) → 1, [1.8, 3] → 2. Works on scalars (returns int) and arrays.
    """
    r = np.asarray(rating, dtype=float)
    if not np.all(np.isfinite(r)) or np.any((r < LIKERT_MIN) | (r > LIKERT_MAX)):
        raise ValueError(f"ratings must be finite numbers in [-3, 3], got {rating!r}")
    low, high = LIKERT_THRESHOLDS
    magnitude = np.where(np.abs(r) >= high, 2, np.where(np.abs(r) >= low, 1, 0))
    theta = (np.sign(r) * magnitude).astype(int)
    return int(theta) if theta.ndim == 0 else theta


def variant_name(exponents: Sequence[float]) -> str:
    return "_".join(exponent_label(e) for e in exponents)


def variant_grid() -> list[Variant]:
    """The 125 variants in canonical order: speed θ slowest, steering θ fastest, each −2 → 2
    (the order of the published zoo)."""
    grid = []
    for ts in THETAS:
        for tp in THETAS:
            for th in THETAS:
                exponents = tuple(theta_to_exponent(t) for t in (ts, tp, th))
                grid.append(Variant((ts, tp, th), exponents, variant_name(exponents)))
    return grid


def _check_reward(reward: str) -> bool:
    if reward not in REWARD_KINDS:
        raise ValueError(f"unknown reward {reward!r}; choose one of {REWARD_KINDS}")
    return reward == "shaped"


def _check_exponents(exponents) -> np.ndarray:
    e = np.asarray(exponents, dtype=float)
    if e.shape != (3,):
        raise ValueError(
            f"exponents must be 3 numbers (speed, position, steering), got {exponents!r}")
    if not np.all(np.isfinite(e)) or np.any(e <= 0):
        raise ValueError(f"exponents must be finite and > 0, got {exponents!r}")
    return e


def straight_steps(direction: int, speed: int) -> int:
    """Steps for the car to reach its goal driving straight at ``speed`` px per step."""
    start, goal = CAR_START[direction, 0], GOAL_POINT[direction, 0]
    if direction == 0:  # goal inside the rect: left > goal - 60
        return math.ceil((goal - (CAR_W - 1) - start) / speed)
    return math.ceil((start - goal) / speed)


def straight_step_costs(direction: int, exponents: np.ndarray, shaped: bool) -> np.ndarray:
    """Per-step rewards (without any goal bonus) of the straight full-speed drive, in float64,
    by the same formulas as ``jaxcross.reward`` with p clipped (the paper preset)."""
    n = straight_steps(direction, 3)
    if not shaped:
        return np.full(n, FIXED_STEP)  # the straight drive never leaves the road
    sign = 1 if direction == 0 else -1
    centre_x = CAR_START[direction, 0] + CAR_W // 2 + sign * 3 * np.arange(1, n + 1)
    centre_y = CAR_START[direction, 1] + CAR_H // 2
    d = np.abs(centre_x - GOAL_POINT[direction, 0]) + abs(centre_y - GOAL_POINT[direction, 1])
    p = np.clip((POSITION_SCALE - d) / POSITION_SCALE + 1e-15, np.finfo(float).tiny, 1.0)
    heading = np.where(np.arange(n) == 0, 0.5, 1.0)  # first move follows the zero move
    a_speed, a_position, a_steering = exponents
    return (1.0**a_speed - 1.0) + (p**a_position - 1.0) + (heading**a_steering - 1.0)


def _params(**leaves) -> EnvParams:
    dtype = jnp.result_type(float)
    cast = {
        k: jnp.asarray(v, jnp.int32 if k in ("time_limit", "ped_model") else None)
        for k, v in leaves.items()
    }
    cast = {k: (v.astype(dtype) if jnp.issubdtype(v.dtype, jnp.floating) else v)
            for k, v in cast.items()}
    return EnvParams(**cast)


def reference_params(exponents=(1.0, 1.0, 1.0), reward: str = "shaped") -> EnvParams:
    """The original simulator, quirks included (see the spec, Part 1)."""
    shaped = _check_reward(reward)
    e = _check_exponents(exponents)
    return _params(
        exponents=e,
        shaped=shaped,
        collision_reward=-np.inf,
        offroad_cost=SHAPED_OFFROAD if shaped else FIXED_OFFROAD - FIXED_STEP,
        offroad_masks_collision=True,
        fixed_step_reward=FIXED_STEP,
        goal_p_value=REFERENCE_GOAL_P,
        fixed_goal_reward=REFERENCE_FIXED_GOAL,
        goal_bonus=np.zeros(2),
        clip_position=False,
        time_limit=np.full(2, REFERENCE_TIME_LIMIT),
        timeout_terminal=True,
        ped_model=0,
        ped_speed=PAPER_PED_SPEED,
        ped_turn=0.0,
        ped_max_heading=0.0,
    )


def paper_time_limits() -> np.ndarray:
    """Per direction: the steps to the goal at speed 1, plus one."""
    return np.array([straight_steps(d, 1) + 1 for d in (0, 1)])


def paper_exponent_params(exponents, reward: str = "shaped") -> EnvParams:
    """The paper preset for any positive exponents (``paper_params`` takes θ)."""
    shaped = _check_reward(reward)
    e = _check_exponents(exponents) if shaped else np.ones(3)
    bonus = np.array([-straight_step_costs(d, e, shaped).sum() for d in (0, 1)])
    limits = paper_time_limits()
    worst_step = 3.0 - SHAPED_OFFROAD if shaped else -FIXED_OFFROAD
    return _params(
        exponents=e,
        shaped=shaped,
        collision_reward=-PAPER_COLLISION_MARGIN * (worst_step * limits.max() + 1.0),
        offroad_cost=SHAPED_OFFROAD if shaped else FIXED_OFFROAD - FIXED_STEP,
        offroad_masks_collision=False,
        fixed_step_reward=FIXED_STEP,
        goal_p_value=np.nan,
        fixed_goal_reward=np.nan,
        goal_bonus=bonus,
        clip_position=True,
        time_limit=limits,
        timeout_terminal=False,
        ped_model=1,
        ped_speed=PAPER_PED_SPEED,
        ped_turn=PAPER_PED_TURN,
        ped_max_heading=PAPER_PED_MAX_HEADING,
    )


def _theta_exponents(theta) -> np.ndarray:
    t = np.asarray(theta)
    if t.shape != (3,):
        raise ValueError(f"theta must be 3 integers (speed, position, steering), got {theta!r}")
    return theta_to_exponent(t)


def paper_params(theta=(0, 0, 0), reward: str = "shaped") -> EnvParams:
    """The paper preset for θ = (speed, position, steering) ∈ {−2..2}³."""
    return paper_exponent_params(_theta_exponents(theta), reward)


def make_params(preset: str = "paper", theta=(0, 0, 0), reward: str = "shaped") -> EnvParams:
    """Params of a preset by name, for a θ triple."""
    if preset == "paper":
        return paper_params(theta, reward)
    if preset == "reference":
        return reference_params(_theta_exponents(theta), reward)
    raise ValueError(f"unknown preset {preset!r}; choose one of {PRESETS}")
