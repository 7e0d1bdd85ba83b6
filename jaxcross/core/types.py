"""Types and fixed geometry of the crossing world.

Coordinates are screen pixels, x to the right, y down; a rect is (left, top, width, height).

* ``EnvState``  — everything the dynamics need, explicit (no hidden Python state).
* ``EnvParams`` — everything the presets, the 125 reward variants and the two reward kinds differ
  in, as traced leaves: a stacked ``EnvParams`` (leading batch axis on every leaf) serves all of
  them with one compiled step.
* ``Observation`` — ``features`` float32[14] and ``action_mask`` bool[25].

Observation layout (raw pixels, as the original simulator)::

    [car left, car top, 60, 30,  0, 0, 0, 0,  ped left, ped top, 16, 25,  goal x, goal y]

The four zeros are an unused second-vehicle slot — with ``EnvParams.observe_motion`` its first
two numbers are the pedestrian's last displacement (dx, dy) in px, with
``EnvParams.observe_car_motion`` its last two the car's own last move (dx, dy) in px; the
pedestrian block is all zeros once the pedestrian has left the screen.

Actions: ``a < 24`` moves in direction ``a % 8`` at speed ``a // 8 + 1`` px; 24 is the no-op.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

SCREEN_W, SCREEN_H = 640, 480
ROAD_RECT = (0, 192, 640, 96)
FOOTPATH_RECT = (288, 0, 64, 480)
CAR_W, CAR_H = 60, 30
# The car's top-left range (inclusive) in which its centre stays on screen: what the action
# mask keeps it in (``dynamics.action_mask``).
CAR_LOW = (-(CAR_W // 2), -(CAR_H // 2))
CAR_HIGH = (SCREEN_W - 1 - CAR_W // 2, SCREEN_H - 1 - CAR_H // 2)
PED_W, PED_H = 16, 25
NUM_ACTIONS = 25
NOOP = 24
OBS_SIZE = 14

LEFT_TO_RIGHT, RIGHT_TO_LEFT = 0, 1
DIRECTION_NAMES = ("left_to_right", "right_to_left")
# Per direction: the car's starting top-left and its goal point. The original shifted the start
# 60 px in y as well as x by a broadcasting slip, so the cars ride on the road's edges.
CAR_START = np.array([[60, 265], [580, 185]], dtype=np.int32)
GOAL_POINT = np.array([[640, 280], [0, 200]], dtype=np.int32)
PED_SPAWN = (320, 420)  # spawn top-left before the ±2 px noise

# Unit displacement per direction index: down, down-left, left, up-left, up, up-right, right,
# down-right (y grows downwards).
DIRECTIONS = np.array(
    [[0, 1], [-1, 1], [-1, 0], [-1, -1], [0, -1], [1, -1], [1, 0], [1, 1]], dtype=np.int32
)
# Displacement of every action, shape (25, 2): speed = a // 8 + 1, the no-op moves nothing.
ACTION_MOVES = np.concatenate(
    [np.tile(DIRECTIONS, (3, 1)) * np.repeat(np.arange(1, 4), 8)[:, None], np.zeros((1, 2))]
).astype(np.int32)

REWARD_KINDS = ("shaped", "fixed")
# The original's rotation quirk, the paper's 2 px walk, or a participant-like walker (keys).
PED_MODELS = ("reference", "heading", "walker")
REFERENCE_PED, HEADING_PED, WALKER_PED = 0, 1, 2
# A walker's style, drawn per episode between EnvParams.walker_low and walker_high (see
# ``jaxcross.core.dynamics.walker_step``): steps standing at the spawn; share of steps with "up"
# held; chance per step of starting a pause; mean pause length (steps); chance per step of
# starting a sideways run; chance per step of a step back; waits at the kerb while the car's
# centre is this close horizontally (0: never); a darting walker stands at the kerb until the
# car is this close, then crosses at full speed (0: never); steps standing at the kerb on
# arrival, whatever the car does.
WALKER_FIELDS = ("delay", "duty", "pause_rate", "pause_steps", "side_rate", "back_rate",
                 "caution", "dart", "kerb_wait")
WALKER_SIZE = len(WALKER_FIELDS)
MIX_SIZE = 9  # walker styles a params can mix: an episode's walker is one of them
KEY_STEP = 2.0  # px per held key per axis per step: the keyboard pedestrian's speed
KERB_Y = 288  # the road's bottom edge: a walker at the kerb has its top in [KERB_Y, KERB_Y + 12)
KERB_BAND = 12


class Observation(NamedTuple):
    """What the agent sees: 14 raw numbers and which of the 25 actions are valid."""

    features: jax.Array  # float32[14]
    action_mask: jax.Array  # bool[25]


@struct.dataclass
class EnvState:
    """The full state of one crossing episode."""

    car: jax.Array  # int32[2] car top-left
    last_move: jax.Array  # int32[2] displacement of the last car move (zeros at reset)
    ped: jax.Array  # float[2] pedestrian top-left
    ped_heading: jax.Array  # float[] pedestrian heading, radians from "up" (heading model only)
    ped_present: jax.Array  # bool[] False once the pedestrian has left the screen
    direction: jax.Array  # int32[] LEFT_TO_RIGHT or RIGHT_TO_LEFT
    time: jax.Array  # int32[] steps taken
    ped_kind: jax.Array  # int32[] this episode's pedestrian model (index into PED_MODELS)
    walker: jax.Array  # float[WALKER_SIZE] this episode's walker style (walker model only)
    ped_pause: jax.Array  # int32[] steps left of the walker's current pause or kerb wait
    ped_side: jax.Array  # int32[] signed steps left of its current sideways run
    ped_kerb: jax.Array  # bool[] the walker has reached the kerb (its kerb wait is spent)
    ped_go: jax.Array  # bool[] a darting walker has started its dash
    ped_motion: jax.Array  # float[2] the pedestrian's last displacement as observed (zeros
    #                         unless EnvParams.observe_motion)
    car_motion: jax.Array  # int32[2] the car's last move as observed (zeros unless
    #                         EnvParams.observe_car_motion): ``observe`` reads the state alone,
    #                         so what it shows is kept here, as with ped_motion


@struct.dataclass
class EnvParams:
    """Traced parameters: presets, reward variants and reward kinds differ only in these.

    Every leaf is an array so that ``jax.tree.map(jnp.stack, ...)`` of many params is a valid
    batch for ``jax.vmap``. Build them with ``paper_params`` / ``reference_params``.
    """

    exponents: jax.Array  # float[3] utility exponents (speed, position, steering)
    shaped: jax.Array  # bool[] shaped reward (True) or fixed reward (False)
    collision_reward: jax.Array  # float[] reward of a collision step (-inf in reference)
    offroad_cost: jax.Array  # float[] added off road: shaped -1, fixed -2 (-3 → -5)
    offroad_masks_collision: jax.Array  # bool[] reference quirk: off road, a collision costs
    #                                      only the off-road cost
    fixed_step_reward: jax.Array  # float[] fixed reward per step on road (-3)
    goal_p_value: jax.Array  # float[] reference quirk: p on the goal step (640); NaN = no swap
    fixed_goal_reward: jax.Array  # float[] reference fixed goal reward (106.83); NaN = none
    goal_bonus: jax.Array  # float[2] per direction, added on the goal step (paper)
    clip_position: jax.Array  # bool[] clip p to (0, 1] (paper) instead of the NaN fallback
    time_limit: jax.Array  # int32[2] per direction: the episode ends when time reaches it
    timeout_terminal: jax.Array  # bool[] a time-out is a termination (reference), else truncation
    ped_model: jax.Array  # int32[] index into PED_MODELS
    heading_share: jax.Array  # float[] walker model: share of episodes walked by the heading
    #                            model instead (a mixture of the paper's and participants' walks)
    walker_low: jax.Array  # float[MIX_SIZE, WALKER_SIZE] per-episode walker style of each
    #                         mixture component: lower bounds
    walker_high: jax.Array  # float[MIX_SIZE, WALKER_SIZE] ... and upper bounds (uniform between)
    walker_weight: jax.Array  # float[MIX_SIZE] probability of each component (sums to 1)
    caution_share: jax.Array  # float[MIX_SIZE] share of each component's walkers that are
    #                            cautious at all
    ped_clamp: jax.Array  # bool[] the walker stays on screen (the keyboard's clamp)
    observe_motion: jax.Array  # bool[] the observation's unused second-vehicle slot shows the
    #                             pedestrian's last displacement (dx, dy): a standing pedestrian
    #                             and a walking one look different (off: the original's zeros)
    observe_car_motion: jax.Array  # bool[] the slot's last two numbers show the car's own last
    #                                 move, the input of the heading term: without it the reward
    #                                 depends on what the network cannot see (off: zeros)
    ped_speed: jax.Array  # float[] px per step (heading model)
    ped_turn: jax.Array  # float[] max heading change per step, radians (heading model)
    ped_max_heading: jax.Array  # float[] bound on |heading| around "up", radians (heading model)


# The shape of one (unstacked) EnvParams leaf, for validating stacked pytrees.
PARAM_LEAF_SHAPES = {
    "exponents": (3,),
    "goal_bonus": (2,),
    "time_limit": (2,),
    "walker_low": (MIX_SIZE, WALKER_SIZE),
    "walker_high": (MIX_SIZE, WALKER_SIZE),
    "walker_weight": (MIX_SIZE,),
    "caution_share": (MIX_SIZE,),
}


def _in_range(low, high):
    return lambda v: np.isfinite(v) & (v >= low) & (v <= high)


def _at_least(low):
    return lambda v: np.isfinite(v) & (v >= low)


def _smallest_normal(v) -> float:
    return float(np.finfo(v.dtype).tiny) if np.issubdtype(v.dtype, np.floating) else 1.0


# What the values of each numeric leaf must be (boolean leaves take any value): a test on the
# leaf as a numpy array and what it says. A NaN or ±inf here does not fail loudly inside the
# world: a NaN speed makes the pedestrian vanish, a NaN exponent makes the reward's NaN fallback
# silently linear, an exponent below the dtype's smallest normal is 0 (or flushed to 0).
PARAM_VALUE_RULES = {
    "exponents": (lambda v: np.isfinite(v) & (v >= _smallest_normal(v)),
                  lambda v: f"finite and ≥ {_smallest_normal(v):.3g} (the smallest normal "
                            f"{v.dtype})"),
    "collision_reward": (lambda v: ~np.isnan(v) & (v < np.inf), "a finite number or -inf"),
    "offroad_cost": (np.isfinite, "finite"),
    "fixed_step_reward": (np.isfinite, "finite"),
    "goal_p_value": (lambda v: ~np.isinf(v), "finite, or NaN for none"),
    "fixed_goal_reward": (lambda v: ~np.isinf(v), "finite, or NaN for none"),
    "goal_bonus": (np.isfinite, "finite"),
    "time_limit": (_at_least(1), "at least 1 step"),
    "ped_model": (_in_range(0, len(PED_MODELS) - 1),
                  f"an index into {PED_MODELS} (0..{len(PED_MODELS) - 1})"),
    "heading_share": (_in_range(0, 1), "a share in [0, 1]"),
    "walker_low": (_at_least(0), "finite and ≥ 0"),
    "walker_high": (_at_least(0), "finite and ≥ 0"),
    "walker_weight": (_at_least(0), "finite and ≥ 0"),
    "caution_share": (_in_range(0, 1), "a share in [0, 1]"),
    "ped_speed": (_at_least(0), "finite and ≥ 0 px per step"),
    "ped_turn": (_at_least(0), "finite and ≥ 0 radians"),
    "ped_max_heading": (_at_least(0), "finite and ≥ 0 radians"),
}


def _first_bad(name: str, ok: np.ndarray, values: np.ndarray, what: str) -> str | None:
    if ok.all():
        return None
    index = tuple(int(i) for i in np.argwhere(~ok)[0])
    where = f"[{', '.join(map(str, index))}]" if index else ""
    value = values[index].item()
    shown = f"{value:.6g}" if isinstance(value, float) else repr(value)
    return f"EnvParams.{name}{where} must be {what}, got {shown}"


def _value_problem(params: EnvParams) -> str | None:
    """The first leaf value that breaks the world, as a one-line message (None: all fine)."""
    leaves = {name: np.asarray(getattr(params, name)) for name in PARAM_VALUE_RULES}
    for name, (test, what) in PARAM_VALUE_RULES.items():
        v = leaves[name]
        problem = _first_bad(name, np.asarray(test(v)), v, what(v) if callable(what) else what)
        if problem:
            return problem
    low, high = leaves["walker_low"], leaves["walker_high"]
    problem = _first_bad("walker_high", high >= low, high, "≥ walker_low (a range low..high)")
    if problem:
        return problem
    total = leaves["walker_weight"].sum(axis=-1)
    return _first_bad("walker_weight's sum", total > 0, total, "> 0 (a mixture needs a weight)")


def check_params(params: EnvParams, batch_ndim: int = 0) -> tuple[int, ...]:
    """Check that every leaf has its per-env shape behind ``batch_ndim`` shared batch axes and,
    where the leaves are concrete (not traced under ``jit``/``vmap``), values that keep the
    world sound (``PARAM_VALUE_RULES``: no NaN speed, no NaN or underflowing exponent, ...).

    Returns the batch shape. Raises ``ValueError`` naming the first leaf that does not fit, so
    a wrongly stacked or broken pytree fails here, not deep inside ``jax.vmap`` or silently in
    the rewards. Traced params cannot be checked: check concrete ones before ``jit`` (the
    presets' constructors and ``stack_params`` do).
    """
    if not isinstance(params, EnvParams):
        raise TypeError(f"expected EnvParams, got {type(params).__name__}")
    batch: tuple[int, ...] | None = None
    for name in EnvParams.__dataclass_fields__:
        leaf = jnp.shape(getattr(params, name))
        want = PARAM_LEAF_SHAPES.get(name, ())
        if len(leaf) != batch_ndim + len(want) or tuple(leaf[batch_ndim:]) != want:
            raise ValueError(
                f"EnvParams.{name} has shape {leaf}; expected {batch_ndim} batch axes followed by "
                f"{want}"
            )
        if batch is None:
            batch = tuple(leaf[:batch_ndim])
        elif tuple(leaf[:batch_ndim]) != batch:
            raise ValueError(
                f"EnvParams.{name} has batch shape {tuple(leaf[:batch_ndim])}, but earlier leaves "
                f"have {batch}: stack every leaf of every params the same way"
            )
    if not any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree.leaves(params)):
        problem = _value_problem(params)
        if problem:
            raise ValueError(problem)
    return batch or ()


def stack_params(params: list[EnvParams]) -> EnvParams:
    """Stack params along a new leading axis (the variant axis) for ``jax.vmap``."""
    if not params:
        raise ValueError("stack_params needs at least one EnvParams")
    for p in params:
        check_params(p)
    return jax.tree.map(lambda *xs: jnp.stack(xs), *params)


