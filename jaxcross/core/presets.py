"""The two presets and the named pedestrians (θ, Eq. 4 and the variant grid: ``jaxcross.spec``).

* ``reference`` — the original simulator step for step, quirks included.
* ``paper`` (default) — what the paper describes, with the simulator's defects fixed: a 2 px/step
  pedestrian the car can always escape, a finite collision penalty worse than any collision-free
  return, a goal bonus that makes the straight full-speed return exactly 0, p clipped to (0, 1],
  and a time limit of the distance to the goal at speed 1 plus one step, as a truncation.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from jaxcross.core.reward import POSITION_SCALE
from jaxcross.core.types import (
    CAR_H,
    CAR_START,
    CAR_W,
    GOAL_POINT,
    HEADING_PED,
    MIX_SIZE,
    REFERENCE_PED,
    REWARD_KINDS,
    WALKER_FIELDS,
    WALKER_PED,
    WALKER_SIZE,
    EnvParams,
    check_params,
)
from jaxcross.spec import (  # noqa: F401  (re-exported: the presets' public names)
    LIKERT_MAX,
    LIKERT_MIN,
    LIKERT_THRESHOLDS,
    PRESETS,
    TERMS,
    THETAS,
    Variant,
    exponent_label,
    likert_to_theta,
    theta_to_exponent,
    variant_grid,
    variant_name,
)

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


_NO_WALKER = dict(heading_share=0.0, walker_low=np.zeros((MIX_SIZE, WALKER_SIZE)),
                  walker_high=np.zeros((MIX_SIZE, WALKER_SIZE)),
                  walker_weight=np.full(MIX_SIZE, 1.0 / MIX_SIZE),
                  caution_share=np.zeros(MIX_SIZE), ped_clamp=False)


def _check_reward(reward: str) -> bool:
    if reward not in REWARD_KINDS:
        raise ValueError(f"unknown reward {reward!r}; choose one of {REWARD_KINDS}")
    return reward == "shaped"


def _check_exponents(exponents) -> np.ndarray:
    """3 positive exponents that the float dtype the params are stored in (float32, or float64
    under ``jax_enable_x64``) holds as normal numbers: 1e-300 would be stored as 0.0."""
    try:
        e = np.asarray(exponents, dtype=float)
    except (TypeError, ValueError):
        e = np.zeros(0)
    if e.shape != (3,):
        raise ValueError(
            f"exponents must be 3 numbers (speed, position, steering), got {exponents!r}")
    if not np.all(np.isfinite(e)) or np.any(e <= 0):
        raise ValueError(f"exponents must be finite and > 0, got {exponents!r}")
    info = np.finfo(jnp.result_type(float))
    if np.any(e < info.tiny) or np.any(e > info.max):
        raise ValueError(f"exponents must lie in [{info.tiny:.3g}, {info.max:.3g}] to be stored "
                         f"as {info.dtype} without under- or overflow, got {exponents!r}")
    return e


def straight_steps(direction: int, speed: int) -> int:
    """Steps for the car to reach its goal driving straight at ``speed`` px per step."""
    start, goal = CAR_START[direction, 0], GOAL_POINT[direction, 0]
    if direction == 0:  # goal inside the rect: left > goal - 60
        return math.ceil((goal - (CAR_W - 1) - start) / speed)
    return math.ceil((start - goal) / speed)


def straight_step_costs(direction: int, exponents: np.ndarray, shaped: bool) -> np.ndarray:
    """Per-step rewards (without any goal bonus) of the straight full-speed drive, in float64,
    by the same formulas as ``jaxcross.core.reward`` with p clipped (the paper preset)."""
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
    params = EnvParams(**cast)
    check_params(params)
    return params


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
        ped_model=REFERENCE_PED,
        ped_speed=PAPER_PED_SPEED,
        ped_turn=0.0,
        ped_max_heading=0.0,
        observe_motion=False,
        observe_car_motion=False,
        **_NO_WALKER,
    )


def paper_time_limits() -> np.ndarray:
    """Per direction: the steps to the goal at speed 1, plus one."""
    return np.array([straight_steps(d, 1) + 1 for d in (0, 1)])


def paper_exponent_params(exponents, reward: str = "shaped") -> EnvParams:
    """The paper preset for any positive exponents (``paper_params`` takes θ)."""
    shaped = _check_reward(reward)
    e = _check_exponents(exponents)
    e = e if shaped else np.ones(3)  # the fixed reward has no utility: checked, not used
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
        ped_model=HEADING_PED,
        ped_speed=PAPER_PED_SPEED,
        ped_turn=PAPER_PED_TURN,
        ped_max_heading=PAPER_PED_MAX_HEADING,
        observe_motion=False,
        observe_car_motion=False,
        **_NO_WALKER,
    )


def _theta_exponents(theta) -> np.ndarray:
    t = np.asarray(theta)
    if t.shape != (3,):
        raise ValueError(f"theta must be 3 integers (speed, position, steering), got {theta!r}")
    return theta_to_exponent(t)


def paper_params(theta=(0, 0, 0), reward: str = "shaped") -> EnvParams:
    """The paper preset for θ = (speed, position, steering) ∈ {−2..2}³."""
    return paper_exponent_params(_theta_exponents(theta), reward)


def make_params(preset: str = "paper", theta=(0, 0, 0), reward: str = "shaped",
                pedestrian: str | None = None, observe_motion: bool = False,
                observe_car_motion: bool = False) -> EnvParams:
    """Params of a preset by name, for a θ triple, with the preset's own pedestrian or a named
    one of ``PEDESTRIANS``; ``observe_motion`` shows the pedestrian's last displacement in the
    observation's unused slot, ``observe_car_motion`` the car's own last move (what zoos
    trained with them expect, ``Zoo.observation``; the published models expect neither)."""
    if preset == "paper":
        params = paper_params(theta, reward)
    elif preset == "reference":
        params = reference_params(_theta_exponents(theta), reward)
    else:
        raise ValueError(f"unknown preset {preset!r}; choose one of {PRESETS}")
    params = params.replace(observe_motion=jnp.asarray(bool(observe_motion)),
                            observe_car_motion=jnp.asarray(bool(observe_car_motion)))
    return params if pedestrian is None else with_pedestrian(params, pedestrian)


# --------------------------------------------------------------------------- pedestrians

# Each named walker: ranges (low, high) of the style fields it sets; the others are 0. A
# participant's keys give 2 px per axis per step; every walker here stays on screen (clamped).
_STEADY = {"duty": (1.0, 1.0)}
WALKERS: dict[str, dict] = {
    "start-delay": {**_STEADY, "delay": (30.0, 200.0)},
    "slow": {"duty": (0.25, 0.6)},
    "pauses": {**_STEADY, "pause_rate": (0.01, 0.04), "pause_steps": (10.0, 60.0)},
    "sidesteps": {"duty": (0.7, 1.0), "side_rate": (0.01, 0.03), "back_rate": (0.005, 0.02)},
    "waits-at-kerb": {**_STEADY, "kerb_wait": (30.0, 200.0)},
    "cautious": {"duty": (0.8, 1.0), "caution": (80.0, 250.0)},
    "stays-on-screen": _STEADY,
    # adversarial: stands at the kerb until the car is close, then dashes across
    "darts": {**_STEADY, "dart": (20.0, 70.0)},
    # every behaviour at once, in random combinations (half of them cautious)
    "combined": {"delay": (0.0, 150.0), "duty": (0.25, 1.0), "pause_rate": (0.0, 0.03),
                 "pause_steps": (5.0, 60.0), "side_rate": (0.0, 0.02), "back_rate": (0.0, 0.01),
                 "caution": (60.0, 250.0), "kerb_wait": (0.0, 120.0)},
}
_CAUTION_SHARE = {"cautious": 1.0, "combined": 0.5}
assert len(WALKERS) == MIX_SIZE
# The mixture the zoo trains on: per episode the paper's steady walk (this share) or one of
# the walkers above, each equally likely.
MIXTURE_HEADING_SHARE = 0.2
PEDESTRIANS = ("paper", *WALKERS, "mixture")
SUITE = ("paper", "start-delay", "slow", "pauses", "sidesteps", "waits-at-kerb", "cautious",
         "stays-on-screen", "mixture")


def _component(name: str) -> tuple[list[float], list[float], float]:
    ranges = WALKERS[name]
    return ([ranges.get(f, (0.0, 0.0))[0] for f in WALKER_FIELDS],
            [ranges.get(f, (0.0, 0.0))[1] for f in WALKER_FIELDS], _CAUTION_SHARE.get(name, 0.0))


def mixture_weights(spec: str) -> np.ndarray:
    """The mixture's component probabilities (``EnvParams.walker_weight``, in ``WALKERS``'
    order) from relative weights "NAME:WEIGHT,...": walkers not named weigh 1, so "" gives
    every walker the same share, as ``with_pedestrian("mixture")`` does. ValueError naming
    a bad item."""
    weights = dict.fromkeys(WALKERS, 1.0)
    named: set[str] = set()
    for item in (part.strip() for part in spec.split(",")):
        if not item:
            continue
        name, sep, text = (t.strip() for t in item.partition(":"))
        if name not in WALKERS or not sep:
            raise ValueError(f"walker weight {item!r} is not NAME:WEIGHT with a NAME of "
                             f"{', '.join(WALKERS)}")
        if name in named:
            raise ValueError(f"walker {name!r} is weighted twice")
        try:
            weight = float(text)
        except ValueError:
            weight = math.nan
        if not (math.isfinite(weight) and weight >= 0):
            raise ValueError(f"walker {name!r}: weight {text!r} is not a finite number >= 0")
        weights[name] = weight
        named.add(name)
    total = sum(weights.values())
    if total <= 0:
        raise ValueError("the walker weights are all 0: no walker would be drawn")
    return np.array(list(weights.values())) / total


def with_pedestrian(params: EnvParams, name: str) -> EnvParams:
    """``params`` with the named pedestrian: "paper" (the paper's steady 2 px/step walk that
    leaves the screen, the paper preset's own), one of ``WALKERS``, or "mixture"."""
    if name == "paper":
        return params.replace(ped_model=jnp.asarray(HEADING_PED, jnp.int32),
                              ped_speed=jnp.asarray(PAPER_PED_SPEED, params.ped_speed.dtype),
                              ped_turn=jnp.asarray(PAPER_PED_TURN, params.ped_turn.dtype),
                              ped_max_heading=jnp.asarray(PAPER_PED_MAX_HEADING,
                                                          params.ped_max_heading.dtype),
                              **_cast(_NO_WALKER, params))
    if name not in PEDESTRIANS:
        raise ValueError(f"unknown pedestrian {name!r}; choose one of {PEDESTRIANS}")
    names = list(WALKERS) if name == "mixture" else [name] * MIX_SIZE
    low, high, caution = zip(*(_component(n) for n in names), strict=True)
    leaves = dict(walker_low=low, walker_high=high, caution_share=caution,
                  walker_weight=np.full(MIX_SIZE, 1.0 / MIX_SIZE),
                  heading_share=MIXTURE_HEADING_SHARE if name == "mixture" else 0.0,
                  ped_clamp=True)
    base = with_pedestrian(params, "paper")  # the mixture's heading episodes walk the paper's way
    return base.replace(ped_model=jnp.asarray(WALKER_PED, jnp.int32), **_cast(leaves, params))


def walker_params(params: EnvParams, style: dict, clamp: bool = True) -> EnvParams:
    """``params`` with one fixed walker style (a dict of ``WALKER_FIELDS``; missing fields 0),
    e.g. a simulated participant's."""
    unknown = set(style) - set(WALKER_FIELDS)
    if unknown:
        raise ValueError(f"unknown walker fields {sorted(unknown)}; known: {WALKER_FIELDS}")
    values = np.tile([float(style.get(f, 0.0)) for f in WALKER_FIELDS], (MIX_SIZE, 1))
    leaves = dict(walker_low=values, walker_high=values, heading_share=0.0,
                  walker_weight=np.full(MIX_SIZE, 1.0 / MIX_SIZE),
                  caution_share=np.ones(MIX_SIZE), ped_clamp=clamp)
    out = params.replace(ped_model=jnp.asarray(WALKER_PED, jnp.int32), **_cast(leaves, params))
    check_params(out)  # a NaN or negative style field fails here, not silently in the walk
    return out


def _cast(leaves: dict, like: EnvParams) -> dict:
    """Leaves as arrays of the dtypes ``like`` has for them."""
    return {k: jnp.asarray(v, getattr(like, k).dtype) for k, v in leaves.items()}
